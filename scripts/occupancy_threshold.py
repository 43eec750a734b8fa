"""The occupancy probability above which the controller should stop, picked for precision on validation frames.

    python scripts/occupancy_threshold.py --checkpoint CKPT --data TRAIN_DATA [--split val] [--precision 0.9]
        [--check EVAL_DATA] [--out results/cpu3/occupancy_threshold.md]

The controller brakes when an occupied station of the planned path lies ahead of the ego within
``4 m + 1.5 s * v`` (``PIDController.blocked``). For each frame of the split (``LFPDataModule``'s route split
of ``TRAIN_DATA``, the routes training never saw) and each candidate threshold, the network's plan goes through
``DoubleEdgeInterpreter(occupancy_threshold=P)`` and the controller's rule says whether it would stop for
occupancy; the same rule on the labels' plan and occupancy says whether the expert's answer holds an agent
there. Precision: of the frames where the model would stop, the share where the labels would too; recall: of
the frames where the labels would stop, the share where the model does. The chosen threshold is the smallest
with precision >= ``--precision``; ``--check`` reports the same table on another dataset (the held-out town)
without choosing on it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from lfp_lightning.core.atomic import atomic_write_text
from lfp_lightning.core.structures import Signal, collate_frames
from lfp_lightning.data.datamodule import LFPDataModule
from lfp_lightning.data.dataset import LFPDataset
from lfp_lightning.planning.controller import PIDController
from lfp_lightning.planning.interpreter import DoubleEdgeInterpreter, PlannedPath
from lfp_lightning.training.module import LFPModule

THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995)


def stop_decisions(net: torch.nn.Module, dataset: LFPDataset, thresholds: tuple[float, ...]) -> np.ndarray:
    """``[1 + len(thresholds), frames]`` bool: row 0 the labels' occupancy stop, then the model's at each threshold."""
    controller = PIDController()
    interpreters = [DoubleEdgeInterpreter(occupancy_threshold=p) for p in thresholds]
    label_interpreter = DoubleEdgeInterpreter()
    rows: list[list[bool]] = [[] for _ in range(1 + len(thresholds))]
    with torch.inference_mode():
        for start in range(0, len(dataset), 16):
            batch = collate_frames([dataset[i] for i in range(start, min(start + 16, len(dataset)))])
            assert batch.labels is not None
            output = net(batch.sensors)
            target, speed, gt = batch.sensors.target_point, batch.sensors.ego_speed, batch.labels.lanes
            for b in range(output.batch_size):
                path, occupied = label_interpreter.plan_path(
                    gt.points[b], gt.plan[b], gt.valid[b], occupied=gt.occ[b], target_point=target[b]
                )
                plan = PlannedPath(path, occupied, float(batch.labels.target_speed[b]), Signal.NONE)
                rows[0].append(controller.blocked(plan, float(speed[b])))
            for row, interpreter in zip(rows[1:], interpreters, strict=True):
                for b, plan in enumerate(interpreter.interpret(output, target)):
                    row.append(controller.blocked(plan, float(speed[b])))
    return np.array(rows, bool)


def table(decisions: np.ndarray, thresholds: tuple[float, ...]) -> list[str]:
    labelled = decisions[0]
    lines = [
        f"{len(labelled)} frames, {int(labelled.sum())} where the labels' plan is blocked.",
        "",
        "| threshold | model stops | of which labelled (precision) | labelled stops found (recall) |",
        "|---|---|---|---|",
    ]
    for p, model in zip(thresholds, decisions[1:], strict=True):
        hits = int((model & labelled).sum())
        precision = f"{hits / model.sum():.3f}" if model.any() else "—"
        recall = f"{hits / labelled.sum():.3f}" if labelled.any() else "—"
        lines.append(f"| {p:g} | {int(model.sum())} | {hits} ({precision}) | {recall} |")
    return lines


def choose(decisions: np.ndarray, thresholds: tuple[float, ...], precision: float) -> float | None:
    """The smallest threshold whose precision reaches ``precision`` (a threshold that never stops does not count)."""
    labelled = decisions[0]
    for p, model in zip(thresholds, decisions[1:], strict=True):
        if model.any() and (model & labelled).sum() / model.sum() >= precision:
            return p
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True, help="the training dataset (its split is used)")
    parser.add_argument("--split", default="val", choices=("val", "test"))
    parser.add_argument("--precision", type=float, default=0.9)
    parser.add_argument("--check", type=Path, help="also report (not choose) on this dataset, e.g. the held-out town")
    parser.add_argument("--out", type=Path, help="also write the report here (markdown)")
    args = parser.parse_args(argv)
    if not 0.0 < args.precision <= 1.0:
        parser.error(f"--precision: a share in (0, 1], got {args.precision}")
    module = LFPModule.load_from_checkpoint(args.checkpoint, weights_only=True, map_location="cpu")
    net = module.net.eval()
    datamodule = LFPDataModule(data_dir=str(args.data))
    datamodule.setup("fit")
    routes = datamodule.split_routes[args.split]
    decisions = stop_decisions(net, LFPDataset(args.data, routes), THRESHOLDS)
    chosen = choose(decisions, THRESHOLDS, args.precision)
    lines = [
        f"Occupancy stops of `{args.checkpoint}` (`scripts/occupancy_threshold.py`).",
        "",
        f"Chosen on the {args.split} split of `{args.data}` ({len(routes)} routes):",
        "",
        *table(decisions, THRESHOLDS),
        "",
        f"Smallest threshold with precision >= {args.precision:g}: "
        + (f"**{chosen:g}**." if chosen is not None else "none of the candidates reaches it."),
    ]
    if args.check is not None:
        check = stop_decisions(net, LFPDataset(args.check), THRESHOLDS)
        lines += ["", f"The same on `{args.check}` (reported, not used to choose):", "", *table(check, THRESHOLDS)]
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    if args.out is not None:
        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
