"""``lfp quickstart``: the main job on the embedded default, end to end on a CPU.

1. Generate a small SimTown dataset (the training towns plus the held-out
   evaluation town) unless ``--data`` already holds one; generation resumes
   if it was interrupted.
2. Train the tiny LFP (variant D by default) on the training routes.
3. Test it on the held-out town and print the metric table (written as JSON
   too, with the run's settings).

Sized to finish in a few minutes on two cores (tiny config: 4 cameras at
128×256); every size is an option.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lfp quickstart", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=Path("data/simtown_quickstart"), help="dataset folder (made if absent)")
    p.add_argument("--out", type=Path, default=Path("results/quickstart"), help="logs, checkpoint and metrics JSON")
    p.add_argument("--variant", choices=("A", "B", "C", "D"), default="D", help="ablation variant (paper Table V)")
    p.add_argument("--routes", type=int, default=18, help="routes to generate (round-robin over the towns)")
    p.add_argument("--frames-per-route", type=int, default=6, help="frames per generated route (2 Hz)")
    p.add_argument("--width", type=int, default=256, help="camera image width (pixels) of generated data")
    p.add_argument("--height", type=int, default=128, help="camera image height (pixels) of generated data")
    p.add_argument("--epochs", type=int, default=6, help="training epochs")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="processes for data generation")
    p.add_argument("--num-workers", type=int, default=0, help="DataLoader workers")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def _ensure_dataset(args: argparse.Namespace) -> None:
    from lfp_lightning.simtown.generate import GenerateConfig, generate_dataset
    from lfp_lightning.simtown.towns import EVAL_TOWN, TRAIN_TOWNS

    config = GenerateConfig(
        out=args.data,
        towns=(*TRAIN_TOWNS, EVAL_TOWN),
        routes=args.routes,
        frames_per_route=args.frames_per_route,
        seed=args.seed,
        workers=args.workers,
        width=args.width,
        height=args.height,
        progress=not args.no_progress,
    )
    started = time.perf_counter()
    info = generate_dataset(config)
    frames = sum(int(r["num_frames"]) for r in info.routes)
    print(f"dataset: {args.data} ({len(info.routes)} routes, {frames} frames, {time.perf_counter() - started:.0f} s)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Generate (if needed), train and test; return the test metrics."""
    import lightning.pytorch as pl
    from lightning.pytorch.loggers import CSVLogger

    from lfp_lightning.data import LFPDataModule, read_dataset_info
    from lfp_lightning.loss import LFPLoss
    from lfp_lightning.metrics import default_metrics, report_metrics
    from lfp_lightning.module import LFPModule
    from lfp_lightning.variants import build

    for name in ("routes", "frames_per_route", "epochs", "batch_size", "width", "height"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')}: must be positive, got {getattr(args, name)}")
    _ensure_dataset(args)
    info = read_dataset_info(args.data)
    pl.seed_everything(args.seed, workers=True)
    net = build(args.variant, {"num_lanes": info.n_lanes, "points_per_lane": info.n_points})
    module = LFPModule(net, LFPLoss(), lr=args.lr, warmup_steps=20, metrics=default_metrics())
    datamodule = LFPDataModule(args.data, batch_size=args.batch_size, num_workers=args.num_workers, seed=args.seed)
    trainer = pl.Trainer(
        accelerator="cpu",
        devices=1,
        max_epochs=args.epochs,
        deterministic=True,
        gradient_clip_val=1.0,
        logger=CSVLogger(args.out, name="logs"),
        default_root_dir=args.out,
        enable_progress_bar=not args.no_progress,
        log_every_n_steps=5,
        num_sanity_val_steps=0,
    )
    started = time.perf_counter()
    trainer.fit(module, datamodule=datamodule)
    train_s = time.perf_counter() - started
    results = trainer.test(module, datamodule=datamodule, verbose=False)[0]
    extra = {
        "variant": args.variant,
        "data": str(args.data),
        "test_routes": datamodule.split_routes.get("test", []),
        "epochs": args.epochs,
        "train_seconds": round(train_s, 1),
        "seed": args.seed,
    }
    report_metrics(
        results, args.out / "test_metrics.json", title=f"LFP {args.variant} on the held-out town", extra=extra
    )
    print(f"metrics JSON: {args.out / 'test_metrics.json'}")
    print(json.dumps(extra))
    checkpoint = trainer.checkpoint_callback.best_model_path if trainer.checkpoint_callback else ""  # type: ignore[attr-defined]
    if checkpoint:
        print(f"checkpoint: {checkpoint}")
        print(f"closed loop: lfp evaluate --ckpt {checkpoint} --suite short --out results/closed_loop")
    return dict(results)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        run(args)
    except ValueError as err:
        print(f"lfp quickstart: {err}")
        return 2
    return 0
