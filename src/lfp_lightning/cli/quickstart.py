"""``lfp quickstart``: the main job on the embedded default, end to end on a CPU.

1. Generate a small SimTown dataset (the training towns plus the held-out
   evaluation town) unless ``--data`` already holds one; generation resumes
   if it was interrupted.
2. Train a tiny LFP (variant D by default) on its training routes for a few
   minutes: the whole pipeline, not a model that drives.
3. Test it, the shipped checkpoint of the ``cpu`` recipe
   (``checkpoints/lfp_cpu.ckpt``, trained for about 90 minutes on 2 cores by
   ``scripts/train_cpu.sh``) and the constant per-slot prior shipped beside
   it on the same held-out frames, and print one table of the three, so what
   learning adds is on one screen.
4. Drive the shipped checkpoint in the closed loop on the first
   ``--drive-routes`` routes of the short suite beside SUMO's own driver,
   print the leaderboard table, and record a video of each route.

Sized to finish in under ten minutes on two cores; every size is an option.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from lfp_lightning.variants import VARIANTS

__all__ = ["main"]

SHIPPED = Path("checkpoints/lfp_cpu.ckpt")
SHIPPED_PRIOR = Path("checkpoints/lfp_cpu_prior.npz")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lfp quickstart", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=Path("data/quickstart"), help="dataset folder (made if absent)")
    p.add_argument("--out", type=Path, default=Path("results/quickstart"), help="logs, checkpoint, metrics, videos")
    p.add_argument("--variant", choices=VARIANTS, default="D", help="a registered variant (paper Table V: A-D)")
    p.add_argument("--routes", type=int, default=18, help="routes to generate (round-robin over the towns)")
    p.add_argument("--frames-per-route", type=int, default=6, help="frames per generated route (2 Hz)")
    p.add_argument("--width", type=int, default=128, help="camera image width (pixels); the shipped model's: 128")
    p.add_argument("--height", type=int, default=64, help="camera image height (pixels); the shipped model's: 64")
    p.add_argument("--n-lanes", type=int, default=8, help="N_d lane slots; the shipped model's: 8")
    p.add_argument("--epochs", type=int, default=6, help="training epochs")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="processes for data generation and driving")
    p.add_argument("--num-workers", type=int, default=0, help="DataLoader workers")
    p.add_argument("--checkpoint", type=Path, default=SHIPPED, help="the trained model to compare and drive")
    p.add_argument("--drive-routes", type=int, default=3, help="short-suite routes to drive it on (0: none)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def _ensure_dataset(args: argparse.Namespace) -> None:
    from lfp_lightning.simtown.generate import GenerateConfig, generate_dataset
    from lfp_lightning.simtown.towns import EVAL_TOWN, TRAIN_TOWNS

    config = GenerateConfig.from_args(args, out=args.data, towns=(*TRAIN_TOWNS, EVAL_TOWN))
    started = time.perf_counter()
    info = generate_dataset(config, resume_command="lfp quickstart with the same options (finished routes are kept)")
    frames = sum(int(r["num_frames"]) for r in info.routes)
    print(f"dataset: {args.data} ({len(info.routes)} routes, {frames} frames, {time.perf_counter() - started:.0f} s)")


def _metric_values(results: Mapping[str, Any], prefix: str = "test_") -> dict[str, float]:
    """Metric values without the split prefix and without the loss terms."""
    values = {}
    for name, value in results.items():
        key = name.removeprefix(prefix)
        if not key.startswith("loss"):
            values[key] = float(value)
    return values


def _shipped_columns(args: argparse.Namespace, trainer: Any, datamodule: Any) -> dict[str, dict[str, float]]:
    """Test metrics of the shipped checkpoint and of its constant prior on the same frames (when they fit)."""
    from lfp_lightning.cli.export import checkpoint_rig
    from lfp_lightning.data import read_dataset_info
    from lfp_lightning.training.baseline import ConstantPrior, score
    from lfp_lightning.training.module import LFPModule

    columns: dict[str, dict[str, float]] = {}
    if not args.checkpoint.is_file():
        print(f"no trained checkpoint at {args.checkpoint}: see scripts/train_cpu.sh")
        return columns
    info = read_dataset_info(args.data)
    rig = checkpoint_rig(args.checkpoint)
    if rig is not None and rig.image_size != info.rig.image_size:
        print(f"{args.checkpoint} was trained on {rig.image_size} images, the data has {info.rig.image_size}: skipped")
        return columns
    shipped = LFPModule.load_from_checkpoint(args.checkpoint, weights_only=True, map_location="cpu")
    if shipped.net.num_lanes != info.n_lanes or shipped.net.points_per_lane != info.n_points:
        print(f"{args.checkpoint} predicts {shipped.net.num_lanes} lanes of {shipped.net.points_per_lane} points, "
              f"the data has {info.n_lanes} of {info.n_points}: skipped")  # fmt: skip
        return columns
    columns[args.checkpoint.stem] = _metric_values(trainer.test(shipped, datamodule=datamodule, verbose=False)[0])
    prior_path = args.checkpoint.with_name(f"{args.checkpoint.stem}_prior.npz")
    if prior_path.is_file():
        prior = ConstantPrior.load(prior_path)
        columns["constant prior"] = score(prior, args.data, datamodule.split_routes["test"])
    return columns


def _drive(args: argparse.Namespace) -> None:
    from lfp_lightning.closed_loop.cli import main as evaluate

    out = args.out / "closed_loop"
    videos = args.out / "videos"
    command = ["--ckpt", f"{args.checkpoint.stem}={args.checkpoint}", "--agent", "sumo", "--suite", "short"]
    command += ["--routes", str(args.drive_routes), "--workers", str(args.workers), "--record", str(videos)]
    command += ["--out", str(out), "--seed", str(args.seed)]
    print("closed loop: lfp evaluate " + " ".join(command))
    if evaluate(command) != 0:
        raise ValueError("closed-loop evaluation failed (see above)")
    print(f"closed-loop table: {out / 'table.md'}; videos: {sorted(str(p) for p in videos.rglob('*.mp4'))}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Generate (if needed), train and test; compare with the shipped model; drive it. Returns the quick model's
    test metrics."""
    import lightning.pytorch as pl
    from lightning.pytorch.loggers import CSVLogger

    from lfp_lightning.callbacks.line_progress import LineProgressBar
    from lfp_lightning.core.progress import is_terminal
    from lfp_lightning.data import LFPDataModule, read_dataset_info
    from lfp_lightning.metrics import default_metrics, write_metrics_json
    from lfp_lightning.metrics.report import format_comparison_table
    from lfp_lightning.training.loss import LFPLoss
    from lfp_lightning.training.module import LFPModule
    from lfp_lightning.variants import build

    for name in ("routes", "frames_per_route", "epochs", "batch_size", "width", "height", "n_lanes"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')}: must be positive, got {getattr(args, name)}")
    if args.drive_routes < 0:
        raise ValueError(f"--drive-routes: must be >= 0, got {args.drive_routes}")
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
        callbacks=[] if is_terminal() or args.no_progress else [LineProgressBar()],  # no \r floods in a log file
        log_every_n_steps=5,
        num_sanity_val_steps=0,
    )
    started = time.perf_counter()
    trainer.fit(module, datamodule=datamodule)
    train_s = time.perf_counter() - started
    results = trainer.test(module, datamodule=datamodule, verbose=False)[0]
    columns = {f"quick {args.variant} ({args.epochs} epochs)": _metric_values(results)}
    columns.update(_shipped_columns(args, trainer, datamodule))
    extra = {
        "variant": args.variant,
        "data": str(args.data),
        "test_routes": datamodule.split_routes.get("test", []),
        "epochs": args.epochs,
        "train_seconds": round(train_s, 1),
        "seed": args.seed,
        "compared": {  # NaN (a metric with nothing to score) as null: the file is strict JSON
            name: {k: (v if math.isfinite(v) else None) for k, v in values.items()} for name, values in columns.items()
        },
    }
    print(format_comparison_table(columns, title="held-out town: the quick model, the shipped model, a constant"))
    write_metrics_json(results, args.out / "test_metrics.json", extra=extra)
    print(f"metrics JSON: {args.out / 'test_metrics.json'}")
    print(json.dumps({k: v for k, v in extra.items() if k != "compared"}))
    checkpoint = trainer.checkpoint_callback.best_model_path if trainer.checkpoint_callback else ""  # type: ignore[attr-defined]
    if checkpoint:
        print(f"quick model checkpoint: {checkpoint}")
    if args.drive_routes and args.checkpoint.is_file():
        _drive(args)
    return dict(results)


def _check_args(args: argparse.Namespace) -> None:
    """``ValueError`` for values that would fail only after data generation."""
    if not (math.isfinite(args.lr) and args.lr > 0):
        raise ValueError(f"--lr: must be a finite number > 0, got {args.lr}")
    positive = ("routes", "frames_per_route", "epochs", "batch_size", "workers")
    bad = [f"--{n.replace('_', '-')} {getattr(args, n)}" for n in positive if getattr(args, n) <= 0]
    if bad or args.drive_routes < 0 or args.num_workers < 0:
        raise ValueError(f"need positive {', '.join(positive)} and drive-routes, num-workers >= 0; got {bad or args}")


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        _check_args(args)
        run(args)
    except ValueError as err:
        print(f"lfp quickstart: error: {err}", file=sys.stderr)
        return 2
    return 0
