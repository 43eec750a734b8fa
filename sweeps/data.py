"""The dataset a sweep trains on: the user's, or SimTown data generated for the profile.

``ensure_dataset(data_dir, profile)`` returns a folder holding a format-v1
``dataset.json``. A folder whose ``dataset.json`` indexes routes is used as it
is (one that indexes none is an interrupted generation). Otherwise SimTown
writes one there with the profile's ``lfp generate`` options (default
folder ``data/simtown-<profile>``); ``lfp generate`` keeps finished routes,
so an interrupted generation resumes.
"""

from __future__ import annotations

import os
from pathlib import Path

from lfp_lightning.data.format import read_dataset_info
from sweeps.profiles import Profile

__all__ = ["default_data_dir", "ensure_dataset", "generate_arguments"]


def default_data_dir(profile: Profile) -> Path:
    return Path("data") / f"simtown-{profile.name}"


def generate_arguments(out: Path, profile: Profile, workers: int) -> list[str]:
    """``lfp generate`` argument list for ``profile.generate`` (keys are option names with ``_``)."""
    args = ["--out", str(out), "--workers", str(workers), "--no-progress"]
    for key, value in profile.generate.items():
        option = "--" + key.replace("_", "-")
        args += [option, *map(str, value)] if isinstance(value, (list, tuple)) else [option, str(value)]
    return args


def ensure_dataset(data_dir: str | os.PathLike[str] | None, profile: Profile, workers: int | None = None) -> Path:
    """A dataset folder for ``profile``: ``data_dir`` if it holds one, else SimTown data generated there."""
    folder = Path(data_dir) if data_dir is not None else default_data_dir(profile)
    if (folder / "dataset.json").is_file() and read_dataset_info(folder).routes:
        return folder  # an interrupted generation has a dataset.json that indexes no route yet: it is resumed
    if not profile.generate:
        raise ValueError(
            f"--data: {folder} has no finished dataset.json and profile {profile.name!r} does not generate data; "
            "pass a format-v1 dataset folder"
        )
    from lfp_lightning.simtown.cli import generate_main

    n_workers = workers if workers is not None else max(1, min(4, os.cpu_count() or 1))
    args = generate_arguments(folder, profile, n_workers)
    print(f"sweeps: generating SimTown data: lfp generate {' '.join(args)}", flush=True)
    code = generate_main(args)
    if code != 0 or not (folder / "dataset.json").is_file():
        raise RuntimeError(f"lfp generate {' '.join(args)} failed with exit code {code}")
    return folder
