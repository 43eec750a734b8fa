"""Command-line entry points of SimTown: ``lfp generate`` and ``lfp show``.

Each is ``main(argv) -> int`` (exit code); bad arguments print a clear
message and return 2, like argparse itself.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["generate_main", "generate_parser", "show_main"]


def generate_parser() -> argparse.ArgumentParser:
    from lfp_lightning.simtown.towns import EVAL_TOWN, TOWN_PRESETS

    parser = argparse.ArgumentParser(
        prog="lfp generate",
        description="Generate a SimTown dataset (format v1): SUMO expert routes with 4 cameras, LiDAR and "
        f"double-edge labels. Routes in the held-out town {EVAL_TOWN!r} form the test split.",
    )
    parser.add_argument("--out", required=True, type=_folder, help="dataset folder (created; rerun to resume)")
    parser.add_argument(
        "--towns",
        nargs="+",
        default=list(TOWN_PRESETS),
        metavar="TOWN",
        help=f"town presets ({', '.join(TOWN_PRESETS)}), SUMO .net.xml files or OpenDRIVE .xodr maps (e.g. "
        "CARLA's; converted once with netconvert into ~/.cache/lfp_lightning/networks); default: all presets",
    )
    parser.add_argument(
        "--weathers",
        nargs="+",
        default=[],
        metavar="WEATHER",
        help="weather presets; default: the 13 CARLA ones (ClearNight on request)",
    )
    parser.add_argument("--routes", type=int, default=10, help="number of routes (default 10)")
    parser.add_argument("--frames-per-route", type=int, default=20, help="frames per route at 2 Hz (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes, one route each (default 1)")
    parser.add_argument("--width", type=int, default=256, help="camera image width in pixels (default 256)")
    parser.add_argument("--height", type=int, default=128, help="camera image height in pixels (default 128)")
    parser.add_argument("--n-lanes", type=int, default=12, help="N_d, lanes per frame (default 12)")
    parser.add_argument("--n-points", type=int, default=20, help="N_p, points per lane, both edges (default 20)")
    parser.add_argument(
        "--test-towns",
        nargs="+",
        default=None,
        metavar="TOWN",
        help=f"towns among --towns whose routes form the test split (default {EVAL_TOWN}; e.g. a Town05 .net.xml)",
    )
    parser.add_argument(
        "--signal-camera",
        action="store_true",
        help="also render the narrow signal camera (128x128, HFOV 26 deg, 7 deg up, beside the front camera) that "
        "a signal head reads (docs/simtown.md, traffic-light heads)",
    )
    parser.add_argument(
        "--station-spacing",
        type=float,
        default=4.0,
        metavar="M",
        help="lane stations every M metres from each lane's point nearest the ego (default 4.0)",
    )
    parser.add_argument(
        "--equal-arc-stations",
        action="store_true",
        help="instead, spread each lane's stations at equal arc length over its whole extent in the BEV box",
    )
    parser.add_argument(
        "--perturb",
        type=float,
        default=0.0,
        metavar="P",
        help="share of frames rendered from a perturbed ego pose, labels exact for it (default 0)",
    )
    parser.add_argument(
        "--perturb-lateral", type=float, default=1.0, metavar="M", help="largest sideways shift (default 1.0 m)"
    )
    parser.add_argument(
        "--perturb-yaw", type=float, default=10.0, metavar="DEG", help="largest yaw change (default 10 degrees)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def generate_main(argv: Sequence[str] | None = None) -> int:
    """``lfp generate``; returns 0 on success, 2 on bad arguments, 1 when generation fails."""
    parser = generate_parser()
    given = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(given)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    from lfp_lightning.simtown.generate import GenerateConfig, generate_dataset, town_label

    if args.test_towns is not None:
        absent = [t for t in args.test_towns if town_label(t) not in {town_label(n) for n in args.towns}]
        if absent:
            print(f"lfp generate: error: --test-towns {absent} are not among --towns (their test split would be "
                  "empty)", file=sys.stderr)  # fmt: skip
            return 2

    config = GenerateConfig.from_args(args)
    try:
        config.validate()
        _check_out(args.out)
    except ValueError as err:
        print(f"lfp generate: error: {err}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    try:
        info = generate_dataset(config, resume_command=shlex.join(["lfp", "generate", *given]))
    except ValueError as err:
        print(f"lfp generate: error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:
        print(f"lfp generate: failed: {err}", file=sys.stderr)
        return 1
    seconds = time.perf_counter() - start
    frames = sum(int(r["num_frames"]) for r in info.routes)
    print(f"lfp generate: {len(info.routes)} routes, {frames} frames in {info.root} ({seconds:.1f} s)")  # incl. resumed
    return 0


def _folder(text: str) -> Path:
    """argparse type of ``--out``: a non-empty path (an empty one would write into the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("give a folder; an empty path would write into the current folder")
    return Path(text)


def _check_out(out: Path) -> None:
    """``ValueError`` when the dataset folder cannot be created or written."""
    existing = out
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        raise ValueError(f"--out: {out} cannot be created: {existing} is a file, not a folder")
    import os

    if existing.exists() and not os.access(existing, os.W_OK):
        raise ValueError(f"--out: {existing} is not writable")


def show_main(argv: Sequence[str] | None = None) -> int:
    """``lfp show`` (implemented in ``simtown.show``)."""
    from lfp_lightning.simtown.show import main

    return int(main(argv) or 0)
