"""A town's static world mesh, built once per machine and then read from a disk cache.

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
"""

from __future__ import annotations

import hashlib
import warnings
import zipfile
from functools import cache
from pathlib import Path

import numpy as np

from lfp_lightning.atomic import atomic_write
from lfp_lightning.simtown.opendrive import cache_root
from lfp_lightning.simtown.scene import StaticMesh
from lfp_lightning.simtown.towns import Town

__all__ = ["mesh_cache_path", "static_mesh"]

_FIELDS = ("vertices", "faces", "face_colors", "face_class")


@cache
def _source_digest() -> str:
    """sha256 of the ``simtown`` package's Python sources (the code that builds a mesh)."""
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def mesh_cache_path(town: Town, seed: int = 0, cache_dir: Path | None = None) -> Path:
    """Where the mesh of ``town`` built with ``seed`` is cached (whether or not it exists yet)."""
    digest = hashlib.sha256()
    for part in (town.name, str(seed), _source_digest(), np.__version__):
        digest.update(part.encode() + b"\0")
    digest.update(Path(town.net_file).read_bytes())
    terrain = town.terrain
    for array in (terrain.amplitudes, terrain.wavevectors, terrain.phases, np.float64(terrain.base)):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    root = cache_dir if cache_dir is not None else cache_root() / "meshes"
    return root / f"{town.name}-{digest.hexdigest()[:20]}.npz"


def _read(path: Path) -> StaticMesh | None:
    try:
        with np.load(path, allow_pickle=False) as stored:
            return StaticMesh(*(stored[name] for name in _FIELDS))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None  # missing or unreadable: built again


def static_mesh(town: Town, seed: int = 0, cache_dir: Path | None = None) -> StaticMesh:
    """``world_mesh.build_static_mesh(town, seed)``, read from the cache when it was built before."""
    path = mesh_cache_path(town, seed, cache_dir)
    mesh = _read(path)
    if mesh is not None:
        return mesh
    from lfp_lightning.simtown.world_mesh import build_static_mesh

    mesh = build_static_mesh(town, seed)
    arrays = {name: getattr(mesh, name) for name in _FIELDS}
    try:
        atomic_write(path, lambda handle: np.savez(handle, **arrays))  # type: ignore[arg-type]
    except OSError as err:  # a read-only or full cache folder costs the next command a rebuild, nothing else
        warnings.warn(f"SimTown mesh cache: cannot write {path} ({err}); the mesh is rebuilt next time", stacklevel=2)
    return mesh
