"""Each loss term's share of the gradient, for a checkpoint's network under one or more training configs' losses.

    python scripts/loss_gradient_shares.py --checkpoint checkpoints/lfp_cpu.ckpt --data DATA \
        --config configs/cpu.yaml --config configs/cpu_v3.yaml [--batches 6] [--out results/cpu/gradient_shares.md]

For every config, its ``model.loss`` is built and, on the same ``--batches`` training batches of ``--data``
(batch 8, the first frames of the first routes), each weighted term's gradient L2 norm is taken on two
parameter sets: the shared image backbone (what every lane, plan, speed and occupancy term trains) and the
whole network. The table gives each term's share of the summed norms, averaged over the batches (a term the
network cannot reach, such as a separate signal head's, is 0 on the backbone).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import Any

import torch
import yaml

from lfp_lightning.core.atomic import atomic_write_text
from lfp_lightning.core.structures import collate_frames
from lfp_lightning.data.dataset import LFPDataset
from lfp_lightning.training.loss import LFPLoss, gradient_shares
from lfp_lightning.training.module import LFPModule


def _build(spec: Any) -> Any:
    """A LightningCLI ``class_path`` / ``init_args`` mapping -> the object (nested specs built first)."""
    if isinstance(spec, dict) and "class_path" in spec:
        module, _, name = str(spec["class_path"]).rpartition(".")
        args = {key: _build(value) for key, value in (spec.get("init_args") or {}).items()}
        return getattr(importlib.import_module(module), name)(**args)
    if isinstance(spec, list):
        return [_build(v) for v in spec]
    return spec


def _loss(config: Path) -> LFPLoss:
    spec = (yaml.safe_load(config.read_text()) or {}).get("model", {}).get("loss")
    if spec is None:
        raise SystemExit(f"{config}: no model.loss section")
    loss = _build(spec)
    if not isinstance(loss, LFPLoss):
        raise SystemExit(f"{config}: model.loss is a {type(loss).__name__}, not an LFPLoss")
    return loss


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True, help="a dataset folder (dataset.json)")
    parser.add_argument("--config", type=Path, action="append", required=True, help="a training config (repeat)")
    parser.add_argument("--batches", type=int, default=6)
    parser.add_argument("--out", type=Path, default=None, help="also write the table here (markdown)")
    args = parser.parse_args(argv)
    if args.batches < 1:
        parser.error("--batches: must be at least 1")
    torch.manual_seed(0)
    module = LFPModule.load_from_checkpoint(args.checkpoint, weights_only=True, map_location="cpu")
    net = module.net.train()
    dataset = LFPDataset(args.data)
    step = max(len(dataset) // (8 * args.batches), 1) * 8  # batches spread over the dataset
    batches = [collate_frames([dataset[i * step + k] for k in range(8)]) for i in range(args.batches)]
    backbone = [p for p in net.image_branch.backbone.parameters() if p.requires_grad]
    everything = [p for p in net.parameters() if p.requires_grad]
    rows = []
    for config in args.config:
        loss = _loss(config)
        sums: dict[str, list[float]] = {}
        for batch in batches:
            output = net(batch.sensors)
            terms = loss(output, batch, loss.match(output, batch))
            for label, params in (("backbone", backbone), ("all", everything)):
                for name, (_, share) in gradient_shares(loss, terms, params).items():
                    sums.setdefault(f"{name}/{label}", []).append(share)
        rows.append((config, {key: sum(v) / len(v) for key, v in sums.items()}))
    names = list(LFPLoss().weights)
    lines = [
        f"Gradient share of each weighted loss term (`{args.checkpoint}`, {args.batches} batches of 8 from "
        f"`{args.data}`): backbone / whole network.",
        "",
        "| config | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for config, shares in rows:
        cells = [f"{shares[f'{n}/backbone']:.3f} / {shares[f'{n}/all']:.3f}" for n in names]
        lines.append(f"| `{config}` | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    if args.out is not None:
        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
