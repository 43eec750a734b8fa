"""A town's lifted lanes, built once per machine and then read from a disk cache (``<cache>/lanes/``).

``towns.lift_lanes`` costs 0.12 s of CPU in the evaluation town, and every command that loads a town needs
it. ``lifted_lanes`` keeps the result as an uncompressed ``.npz`` under ``<cache>/lanes/`` (``<cache>``:
``opendrive.cache_root()``, ``$LFP_CACHE_DIR`` first), its name a hash of the town's name, the bytes of its
SUMO network, its terrain and the source of the ``simtown`` package (a code change builds afresh). Files are
written atomically; one that cannot be read is rebuilt and replaced. ``mesh_store`` does the same for the
static world mesh with the key and writer defined here.
"""

from __future__ import annotations

import hashlib
import warnings
import zipfile
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from lfp_lightning.core.atomic import atomic_write
from lfp_lightning.simtown.lane_shapes import LaneShape, lift_lanes
from lfp_lightning.simtown.opendrive import cache_root
from lfp_lightning.simtown.terrain import Terrain

__all__ = ["UNREADABLE", "lanes_cache_path", "lifted_lanes", "world_key", "write_cache"]

UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)  # a missing or broken file: built again


@cache
def _source_digest() -> str:
    """sha256 of the ``simtown`` package's Python sources (the code that builds a mesh)."""
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def world_key(name: str, net_file: Path, terrain: Terrain, *extra: str) -> str:
    """Hex digest of a town's name, network bytes, terrain, the ``simtown`` code and ``extra``."""
    digest = hashlib.sha256()
    for part in (name, *extra, _source_digest(), np.__version__):
        digest.update(part.encode() + b"\0")
    digest.update(Path(net_file).read_bytes())
    for array in (terrain.amplitudes, terrain.wavevectors, terrain.phases, np.float64(terrain.base)):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    return digest.hexdigest()[:20]


def write_cache(path: Path, arrays: dict[str, np.ndarray], what: str) -> None:
    try:
        atomic_write(path, lambda handle: np.savez(handle, **arrays))  # type: ignore[arg-type]
    except OSError as err:  # a read-only or full cache folder costs the next command a rebuild, nothing else
        warnings.warn(f"SimTown {what} cache: cannot write {path} ({err}); built again next time", stacklevel=3)


def lanes_cache_path(name: str, net_file: Path, terrain: Terrain, cache_dir: Path | None = None) -> Path:
    """Where the lifted lanes of the network ``net_file`` on ``terrain`` are cached."""
    root = cache_dir if cache_dir is not None else cache_root() / "lanes"
    return root / f"{name}-{world_key(name, net_file, terrain)}.npz"


def _lane_arrays(lanes: dict[str, LaneShape]) -> dict[str, np.ndarray]:
    """The lanes as flat arrays (no pickled objects): per-lane fields, and all centre lines concatenated."""
    shapes = list(lanes.values())
    return {
        "lane_id": np.array([lane.lane_id for lane in shapes], dtype=str),
        "edge_id": np.array([lane.edge_id for lane in shapes], dtype=str),
        "kind": np.array([lane.kind for lane in shapes], dtype=str),
        "index": np.array([lane.index for lane in shapes], dtype=np.int64),
        "internal": np.array([lane.internal for lane in shapes], dtype=bool),
        "width": np.array([lane.width for lane in shapes], dtype=np.float64),
        "speed": np.array([lane.speed for lane in shapes], dtype=np.float64),
        "sumo_length": np.array([lane.sumo_length for lane in shapes], dtype=np.float64),
        "offsets": np.cumsum([0] + [len(lane.centre) for lane in shapes]).astype(np.int64),
        "centre": np.concatenate([lane.centre for lane in shapes]) if shapes else np.zeros((0, 3)),
        "arc": np.concatenate([lane.arc for lane in shapes]) if shapes else np.zeros(0),
    }


def _read_lanes(path: Path) -> dict[str, LaneShape] | None:
    try:
        with np.load(path, allow_pickle=False) as stored:
            a = {key: stored[key] for key in stored.files}
        lanes = {}
        for k, (lo, hi) in enumerate(zip(a["offsets"][:-1].tolist(), a["offsets"][1:].tolist(), strict=True)):
            lane_id = str(a["lane_id"][k])
            lanes[lane_id] = LaneShape(
                lane_id=lane_id,
                edge_id=str(a["edge_id"][k]),
                index=int(a["index"][k]),
                kind=str(a["kind"][k]),
                internal=bool(a["internal"][k]),
                width=float(a["width"][k]),
                speed=float(a["speed"][k]),
                centre=a["centre"][lo:hi].copy(),
                arc=a["arc"][lo:hi].copy(),
                sumo_length=float(a["sumo_length"][k]),
            )
        return lanes
    except (*UNREADABLE, IndexError):
        return None


def lifted_lanes(
    name: str, net_file: Path, net: Any, terrain: Terrain, cache_dir: Path | None = None
) -> dict[str, LaneShape]:
    """``towns.lift_lanes(net, terrain)``, read from the cache when it was lifted before (``net`` read from
    ``net_file``)."""
    path = lanes_cache_path(name, net_file, terrain, cache_dir)
    lanes = _read_lanes(path)
    if lanes is not None:
        return lanes
    lanes = lift_lanes(net, terrain)
    write_cache(path, _lane_arrays(lanes), "lanes")
    return lanes
