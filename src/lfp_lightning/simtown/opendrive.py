"""OpenDRIVE maps (e.g. a CARLA installation's ``.xodr`` files) converted to SUMO networks by ``netconvert``.

``convert_opendrive`` converts a map once into a cache keyed by the file's
content, the options and the SUMO version (``network_cache_dir``), atomically;
``towns.load_opendrive_town`` turns the result into a town.
"""

from __future__ import annotations

import hashlib
import os
import xml.etree.ElementTree as ET
from pathlib import Path

from lfp_lightning.simtown.sumo_tools import run_network_tool, sumo_binary, sumo_version

__all__ = ["OPENDRIVE_OPTIONS", "cache_root", "convert_opendrive", "network_cache_dir"]

OPENDRIVE_OPTIONS: tuple[str, ...] = (
    "--no-turnarounds.except-deadend",  # U-turns only at dead ends, as in the public SUMO conversions of CARLA's towns
    "--sidewalks.guess",  # CARLA's sidewalks are not driving lanes: SUMO's guessed ones carry the pedestrians
    "--crossings.guess",
)  # traffic lights: netconvert keeps the OpenDRIVE signals' programs (``load_opendrive_town`` guesses if none)


def cache_root() -> Path:
    """SimTown's cache folder on this machine: ``$LFP_CACHE_DIR``, else ``$XDG_CACHE_HOME/lfp_lightning``, else
    ``~/.cache/lfp_lightning``."""
    root = os.environ.get("LFP_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "lfp_lightning"
    )
    return Path(root)


def network_cache_dir() -> Path:
    """Where built and converted SUMO networks are kept: ``cache_root() / "networks"``."""
    return cache_root() / "networks"


def _check_opendrive(path: Path) -> None:
    """``ValueError`` (one line, naming ``path``) unless it is an OpenDRIVE XML file with at least one road."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ValueError(f"{path}: not an OpenDRIVE file: invalid XML ({err})") from None
    except OSError as err:
        raise ValueError(f"{path}: cannot read it ({err.strerror})") from None
    tag = root.tag.rsplit("}", 1)[-1]  # ignore an XML namespace
    if tag != "OpenDRIVE":
        raise ValueError(f"{path}: not an OpenDRIVE file: its root element is <{tag}>, not <OpenDRIVE>")
    if root.find("road") is None and root.find("{*}road") is None:
        raise ValueError(f"{path}: the OpenDRIVE file has no <road>")


def convert_opendrive(xodr: str | os.PathLike[str], cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The SUMO network of the OpenDRIVE map ``xodr``, converted by ``netconvert`` with ``OPENDRIVE_OPTIONS``.

    Cached in ``cache_dir`` (default ``network_cache_dir()``) as ``<stem>-<key>.net.xml``, the key hashing the
    file's bytes, the options and the SUMO version; written to a temp file and renamed (atomic: concurrent
    workers and interrupted runs never leave a partial network). ``ValueError`` (one line, naming the file)
    when the file is missing, not OpenDRIVE, or netconvert cannot convert it; ~1 s for a CARLA town.
    """
    path = Path(xodr)
    if not path.is_file():
        raise ValueError(f"OpenDRIVE file {path} does not exist")
    try:
        content = path.read_bytes()
    except OSError as err:
        raise ValueError(f"{path}: cannot read it ({err.strerror})") from None
    key = hashlib.sha256(content + "\0".join(["", *OPENDRIVE_OPTIONS, sumo_version()]).encode()).hexdigest()[:16]
    out = Path(cache_dir if cache_dir is not None else network_cache_dir()) / f"{path.stem}-{key}.net.xml"
    if out.is_file():
        return out
    _check_opendrive(path)
    command = [str(sumo_binary("netconvert")), "--opendrive-files", str(path), *OPENDRIVE_OPTIONS]
    try:
        run_network_tool([*command, "--no-warnings", "--output-file"], out, f"netconvert {path}")
    except RuntimeError as err:
        lines = [ln.strip() for ln in str(err).splitlines()]
        reason = next((ln for ln in lines if ln.startswith("Error:")), lines[-1] if lines else "no output")
        raise ValueError(f"{path}: netconvert could not convert this OpenDRIVE file ({reason})") from None
    except OSError as err:
        raise ValueError(f"{path}: cannot write its converted network to {out.parent} ({err})") from None
    return out
