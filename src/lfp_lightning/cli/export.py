"""``lfp export``: a training checkpoint reduced to what inference needs (for shipping a model).

A Lightning checkpoint of a fit carries the optimiser and scheduler states,
loop progress and callback states: three times the weights for AdamW. The
exported file keeps ``state_dict`` (optionally in half precision),
``hyper_parameters`` (so ``LFPModule.load_from_checkpoint`` rebuilds the
exact network; class paths at a module's old home are written where the class is now,
``core.trusted.MOVED_CLASS_PATHS``), ``epoch``, ``global_step``, the Lightning version and, with
``--rig DATASET``, the sensor rig the network was trained with
(``sensor_rig``: cameras, image size, LiDAR; ``lfp evaluate`` drives with it
when no ``--rig`` is given). It
opens with ``torch.load(..., weights_only=True)`` and works with
``lfp evaluate --ckpt`` and ``lfp test --ckpt_path``; it cannot resume a fit.
Half-precision weights are cast back to the module's float32 on loading.

    lfp export SRC.ckpt DST.ckpt [--rig DATASET] [--half]
"""

from __future__ import annotations

import argparse
import hashlib
import io
import pickle
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from lfp_lightning.core.atomic import atomic_write
from lfp_lightning.core.trusted import check_class_paths, upgrade_class_paths
from lfp_lightning.data.rig import SensorRig

__all__ = ["RIG_KEY", "checkpoint_rig", "export_checkpoint", "main", "sha256"]

RIG_KEY = "sensor_rig"
_KEPT = (RIG_KEY, "state_dict", "hyper_parameters", "epoch", "global_step", "pytorch-lightning_version")


def export_checkpoint(
    source: str | Path, target: str | Path, half: bool = False, rig: SensorRig | None = None
) -> dict[str, Any]:
    """Write the inference part of checkpoint ``source`` (plus ``rig``) to ``target`` atomically; returns it."""
    try:
        checkpoint = torch.load(source, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as err:
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{source}: not a readable checkpoint ({first_line})") from err
    if not isinstance(checkpoint, dict):
        raise ValueError(f"{source}: not an LFPModule checkpoint (holds a {type(checkpoint).__name__})")
    missing = [key for key in ("state_dict", "hyper_parameters") if key not in checkpoint]
    if missing:
        raise ValueError(f"{source}: not an LFPModule checkpoint (missing {missing})")
    check_class_paths(checkpoint["hyper_parameters"], f"checkpoint {source}")  # as loading it would refuse it
    kept = {key: checkpoint[key] for key in _KEPT if key in checkpoint}
    kept["hyper_parameters"] = upgrade_class_paths(kept["hyper_parameters"])  # moved classes at their homes now
    if rig is not None:
        kept[RIG_KEY] = rig.to_json()
    if half:
        kept["state_dict"] = {
            name: value.half() if value.is_floating_point() else value for name, value in kept["state_dict"].items()
        }
    buffer = io.BytesIO()
    torch.save(kept, buffer)
    atomic_write(target, lambda handle: handle.write(buffer.getvalue()))
    return kept


def checkpoint_rig(path: str | Path) -> SensorRig | None:
    """The sensor rig stored in a checkpoint by ``export_checkpoint(rig=...)``, or None when it holds none."""
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as err:
        raise ValueError(f"checkpoint {path}: not a readable LFPModule checkpoint ({type(err).__name__})") from err
    if not isinstance(checkpoint, dict) or RIG_KEY not in checkpoint:
        return None
    try:
        return SensorRig.from_json(checkpoint[RIG_KEY])
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{path}: bad {RIG_KEY!r} entry ({err})") from err


def sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def main(argv: Sequence[str] | None = None) -> int:
    """``lfp export``; 0 on success, 2 on a bad checkpoint or arguments."""
    parser = argparse.ArgumentParser(prog="lfp export", description=__doc__.split("\n\n")[0])
    parser.add_argument("source", type=Path, help="Lightning checkpoint of an LFPModule fit")
    parser.add_argument("target", type=Path, help="file to write")
    parser.add_argument("--half", action="store_true", help="store floating-point weights in float16")
    parser.add_argument("--rig", type=Path, help="dataset folder whose sensor rig the network was trained with")
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exit_:
        return int(exit_.code or 0)
    if not args.source.is_file():
        print(f"lfp export: error: {args.source} does not exist", file=sys.stderr)
        return 2
    try:
        rig = None
        if args.rig is not None:
            from lfp_lightning.data.format import read_dataset_info

            rig = read_dataset_info(args.rig).rig
        export_checkpoint(args.source, args.target, half=args.half, rig=rig)
    except ValueError as err:
        print(f"lfp export: error: {err}", file=sys.stderr)
        return 2
    size = args.target.stat().st_size / 2**20
    print(f"lfp export: {args.target} ({size:.1f} MiB, sha256 {sha256(args.target)})")
    return 0
