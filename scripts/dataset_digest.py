"""A SimTown dataset's content digest, one SHA-256 per kind of file, to tell whether two machines made the same data.

    python scripts/dataset_digest.py data/simtown-cpu [--out results/ablation_runs/cpu-e4/data_digest.json]

The kinds are the folders of a route (``rgb`` for every ``rgb_<camera>/``, ``lidar``, ``labels``) and ``meta``
for the JSON files (``dataset.json``, each route's ``meta.json``). A kind's digest is the SHA-256 over its files in
path order, each file as its path relative to the dataset and the SHA-256 of its bytes, so a renamed, missing or
changed file changes it. Rendering (``rgb``) and ray casting (``lidar``) run float code whose rounding can depend on
the CPU, while ``labels`` and ``meta`` come from SUMO and the label maker: the kinds say which part moved.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from lfp_lightning.cli.export import sha256
from lfp_lightning.core.atomic import atomic_write_text


def file_kind(relative: Path) -> str:
    """``rgb``, ``lidar``, ``labels`` or ``meta`` for a file's path relative to the dataset folder."""
    if len(relative.parts) == 1 or relative.suffix == ".json":
        return "meta"
    folder = relative.parts[-2]
    return "rgb" if folder.startswith("rgb_") else folder


def dataset_digest(root: Path) -> dict[str, object]:
    """``{"files": {kind: count}, "sha256": {kind: hex}}`` of the dataset at ``root`` (``ValueError`` if it has
    no ``dataset.json``)."""
    if not (root / "dataset.json").is_file():
        raise ValueError(f"{root}: not a dataset folder (no dataset.json)")
    lines: dict[str, list[str]] = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        relative = path.relative_to(root)
        lines.setdefault(file_kind(relative), []).append(f"{relative.as_posix()}\0{sha256(path)}\n")
    kinds = sorted(lines)
    return {
        "files": {kind: len(lines[kind]) for kind in kinds},
        "sha256": {kind: hashlib.sha256("".join(lines[kind]).encode()).hexdigest() for kind in kinds},
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, help="a dataset folder (lfp generate --out)")
    parser.add_argument("--out", type=Path, help="also write the digest here as JSON (atomically)")
    args = parser.parse_args(argv)
    try:
        digest = dataset_digest(args.dataset)
    except (ValueError, OSError) as err:  # not a dataset, or a file that cannot be read (the error names it)
        print(f"dataset_digest: {err}", file=sys.stderr)
        return 2
    text = json.dumps({"dataset": str(args.dataset), **digest}, indent=2) + "\n"
    if args.out is not None:
        atomic_write_text(args.out, text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
