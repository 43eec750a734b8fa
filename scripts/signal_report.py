"""Signal accuracy of a checkpoint on a dataset, overall, per state and by distance to the stop line.

    python scripts/signal_report.py --checkpoint CKPT --data DATA [--out results/cpu3/signal_town_eval.md]

Every frame of ``DATA`` (all its routes) goes through the network; the signal class is the argmax of its
logits. Distances come from each route's ``meta.json`` ``signal_distances_m`` (written by ``lfp generate``
since the far-side signal heads: metres from the ego's front bumper to the stop line of the light its label
names; null where no light is named). Rows: all frames, frames within 10 m of the line, 10-30 m, beyond 30 m,
and frames naming no light; per-state recall; the confusion matrix (rows: label, columns: prediction).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from lfp_lightning.core.atomic import atomic_write_text
from lfp_lightning.core.structures import Signal, collate_frames
from lfp_lightning.data.dataset import LFPDataset
from lfp_lightning.training.module import LFPModule

BANDS = (("within 10 m", 0.0, 10.0), ("10-30 m", 10.0, 30.0), ("beyond 30 m", 30.0, float("inf")))


def _distances(data: Path, dataset: LFPDataset) -> list[float | None]:
    out: list[float | None] = []
    for route in dataset.routes:
        meta = json.loads((data / route / "meta.json").read_text())
        if "signal_distances_m" not in meta:
            raise SystemExit(f"{data / route / 'meta.json'}: no signal_distances_m (generated before they were kept)")
        out.extend(meta["signal_distances_m"])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="also write the report here (markdown)")
    args = parser.parse_args(argv)
    module = LFPModule.load_from_checkpoint(args.checkpoint, weights_only=True, map_location="cpu")
    net = module.net.eval()
    dataset = LFPDataset(args.data)
    distances = _distances(args.data, dataset)
    if len(distances) != len(dataset):
        raise SystemExit(f"{args.data}: {len(distances)} stop-line distances for {len(dataset)} frames")
    labels, predictions = [], []
    with torch.inference_mode():
        for start in range(0, len(dataset), 16):
            batch = collate_frames([dataset[i] for i in range(start, min(start + 16, len(dataset)))])
            predictions.append(net(batch.sensors).signal.argmax(-1))
            assert batch.labels is not None
            labels.append(batch.labels.signal)
    label, pred = torch.cat(labels).numpy(), torch.cat(predictions).numpy()
    distance = np.array([np.nan if d is None else d for d in distances])
    rows = [("all frames", np.ones(len(label), bool))]
    rows += [(name, (distance >= low) & (distance < high)) for name, low, high in BANDS]
    rows.append(("no light named", np.isnan(distance)))
    names = [s.name.lower() for s in Signal]
    lines = [
        f"Signal on `{args.data}` ({len(label)} frames) by `{args.checkpoint}`.",
        "",
        "| frames | n | accuracy | " + " | ".join(f"recall {n}" for n in names) + " |",
        "|---|---|---|" + "---|" * len(names),
    ]
    for name, keep in rows:
        cells = []
        for state in Signal:
            of_state = keep & (label == state)
            cells.append(f"{(pred[of_state] == state).mean():.3f} ({of_state.sum()})" if of_state.any() else "—")
        accuracy = f"{(pred[keep] == label[keep]).mean():.3f}" if keep.any() else "—"
        lines.append(f"| {name} | {keep.sum()} | {accuracy} | " + " | ".join(cells) + " |")
    confusion = np.zeros((len(Signal), len(Signal)), int)
    np.add.at(confusion, (label, pred), 1)
    lines += ["", "Confusion (rows: label, columns: prediction): " + ", ".join(names), ""]
    lines += ["| label | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    lines += [f"| {names[i]} | " + " | ".join(str(v) for v in confusion[i]) + " |" for i in range(len(Signal))]
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    if args.out is not None:
        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
