"""A town's static world mesh and lifted lanes, built once per machine and then read from a disk cache.

``build_static_mesh`` costs about a second of CPU for the evaluation town
(plus SciPy's import), and every ``lfp generate``, ``lfp evaluate`` and
``lfp show`` command needs the same mesh again. ``static_mesh(town, seed)``
keeps it as an uncompressed ``.npz`` under ``<cache>/meshes/`` (``<cache>``:
``opendrive.cache_root()``, ``$LFP_CACHE_DIR`` first). The file name hashes
everything the mesh is a function of: the town's name, the bytes of its SUMO
network, its terrain, the seed, and the source of the ``simtown`` package (a
code change builds afresh), so a cached mesh is bit for bit the one
``build_static_mesh`` returns. Files are written atomically; one that cannot
be read is rebuilt and replaced.

``lifted_lanes`` (``lane_store``, re-exported here) does the same for the town's lane geometry under
``<cache>/lanes/``, keyed by the same network, terrain and code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lfp_lightning.simtown.lane_store import UNREADABLE, lanes_cache_path, lifted_lanes, world_key, write_cache
from lfp_lightning.simtown.opendrive import cache_root
from lfp_lightning.simtown.scene import StaticMesh
from lfp_lightning.simtown.towns import Town

__all__ = ["lanes_cache_path", "lifted_lanes", "mesh_cache_path", "static_mesh"]

_FIELDS = ("vertices", "faces", "face_colors", "face_class")


def mesh_cache_path(town: Town, seed: int = 0, cache_dir: Path | None = None) -> Path:
    """Where the mesh of ``town`` built with ``seed`` is cached (whether or not it exists yet)."""
    root = cache_dir if cache_dir is not None else cache_root() / "meshes"
    return root / f"{town.name}-{world_key(town.name, town.net_file, town.terrain, str(seed))}.npz"


def _read(path: Path) -> StaticMesh | None:
    try:
        with np.load(path, allow_pickle=False) as stored:
            return StaticMesh(*(stored[name] for name in _FIELDS))
    except UNREADABLE:
        return None


def static_mesh(town: Town, seed: int = 0, cache_dir: Path | None = None) -> StaticMesh:
    """``world_mesh.build_static_mesh(town, seed)``, read from the cache when it was built before."""
    path = mesh_cache_path(town, seed, cache_dir)
    mesh = _read(path)
    if mesh is not None:
        return mesh
    from lfp_lightning.simtown.world_mesh import build_static_mesh  # SciPy's import only when a mesh is built

    mesh = build_static_mesh(town, seed)
    write_cache(path, {name: getattr(mesh, name) for name in _FIELDS}, "mesh")
    return mesh
