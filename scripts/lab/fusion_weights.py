"""The CQF fusion weights a checkpoint uses on a dataset split: mean α, β overall and α per lane slot.

    python scripts/lab/fusion_weights.py CKPT DATA [--split test] [--batch-size 8] [--merge-into RESULT.json]

Runs ``trainer.test`` of the checkpoint's network on ``DATA``'s split with ``FusionWeightCallback`` (the callback
``sweeps.ablations`` trains with) and prints the ``test_fusion_*`` values; ``--merge-into`` adds them to the
``test`` entry of an ablation run's ``result.json`` (atomically), for runs trained before the callback existed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lightning.pytorch import Trainer

from lfp_lightning.agents.lfp_agent import load_net
from lfp_lightning.callbacks import FusionWeightCallback
from lfp_lightning.core.atomic import atomic_write_text
from lfp_lightning.data import LFPDataModule, read_dataset_info, resolve_splits
from lfp_lightning.training.module import LFPModule


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("data", type=Path, help="format-v1 dataset folder")
    parser.add_argument("--split", default="test")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--merge-into", type=Path, default=None, help="a result.json to add the values to")
    args = parser.parse_args(argv)
    splits = resolve_splits(read_dataset_info(args.data))
    if not splits.get(args.split):
        parser.error(f"{args.data}: split {args.split!r} is empty or unknown (splits: {sorted(splits)})")
    fusion = FusionWeightCallback()
    module = LFPModule(load_net(args.checkpoint))
    trainer = Trainer(accelerator="cpu", devices=1, logger=False, callbacks=[fusion], enable_progress_bar=False,
                      enable_model_summary=False, enable_checkpointing=False)  # fmt: skip
    datamodule = LFPDataModule(args.data, batch_size=args.batch_size, splits={**splits, "test": splits[args.split]})
    trainer.test(module, datamodule=datamodule, verbose=False)
    values = {name: round(value, 6) for name, value in fusion.last.items()}
    print(json.dumps(values, indent=2))
    if args.merge_into is not None:
        record = json.loads(args.merge_into.read_text())
        record["test"] = {**record["test"], **values}
        atomic_write_text(args.merge_into, json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
