"""SimTown towns: SUMO road networks (``netgenerate`` presets or any ``.net.xml``) on rolling terrain.

Eight training presets and one held-out evaluation town (``town_eval``, the
stand-in for CARLA's Town05) are built with SUMO's ``netgenerate`` (grid,
spider and random layouts; 1–3 lanes each way; 3.2–3.8 m lanes; traffic-light
or priority junctions; sidewalks and crossings for pedestrians), with fixed
seeds so a preset always gives the same network. ``load_network_town`` turns
any SUMO network (e.g. the CARLA towns of CARLA's SUMO co-simulation) into a
town; its lane shapes keep their own z and the terrain is flat.
``load_opendrive_town`` does the same for an OpenDRIVE map (a CARLA
installation's ``.xodr`` files): ``convert_opendrive`` (``opendrive``) converts it once with
SUMO's ``netconvert`` into a cache keyed by the file's content
(``network_cache_dir``).

A ``Town`` holds the sumolib network, the terrain, and every lane's centre
line densified to ≤ 1 m and lifted to 3-D (``LaneShape``), which the world
mesh, the traffic snapshots and the labels share.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.extras import missing_extra
from lfp_lightning.simtown.lane_shapes import LANE_STEP_M, LaneShape, lift_lanes, lift_onto
from lfp_lightning.simtown.lane_store import lifted_lanes
from lfp_lightning.simtown.opendrive import OPENDRIVE_OPTIONS, convert_opendrive, network_cache_dir
from lfp_lightning.simtown.sumo_tools import run_network_tool, sumo_binary, sumo_version
from lfp_lightning.simtown.terrain import Terrain

try:
    import sumolib
except ImportError as err:  # a core install: lfp_lightning without the simtown extra
    raise missing_extra("simtown", err) from err

__all__ = [
    "EVAL_TOWN",
    "LANE_STEP_M",
    "OPENDRIVE_OPTIONS",
    "TOWN_PRESETS",
    "TRAIN_TOWNS",
    "LaneShape",
    "Town",
    "TownPreset",
    "build_network",
    "convert_opendrive",
    "lift_lanes",
    "lift_onto",
    "load_network_town",
    "load_opendrive_town",
    "load_town",
    "network_cache_dir",
    "sumo_binary",
]


@dataclass(frozen=True)
class TownPreset:
    """A ``netgenerate`` recipe: layout arguments, lane count/width, junction type, seed, terrain relief."""

    name: str
    layout: tuple[str, ...]  # netgenerate layout options, e.g. ("--grid", "--grid.number", "4")
    lanes: int = 1  # lanes each way (``--default.lanenumber``)
    lane_width_m: float = 3.5
    junction_type: str = "traffic_light"  # or "priority"
    speed_mps: float = 13.89
    random_lane_number: bool = False  # draw 1..lanes per edge
    seed: int = 0
    relief_m: float = 5.0  # terrain: peak height above the mean

    def netgenerate_args(self) -> list[str]:
        args = [
            *self.layout,
            "--default.lanenumber",
            str(self.lanes),
            "--default.lanewidth",
            f"{self.lane_width_m:.2f}",
            "--default-junction-type",
            self.junction_type,
            "--default.speed",
            f"{self.speed_mps:.2f}",
            "--sidewalks.guess",
            "--crossings.guess",
            "--no-turnarounds",
            "--seed",
            str(self.seed),
        ]
        if self.random_lane_number:
            args.append("--random-lanenumber")
        return args


def _grid(nx: int, ny: int, length: float) -> tuple[str, ...]:
    return ("--grid", "--grid.x-number", str(nx), "--grid.y-number", str(ny), "--grid.length", f"{length:.1f}")


def _spider(arms: int, circles: int, radius: float) -> tuple[str, ...]:
    return (
        "--spider",
        "--spider.arm-number",
        str(arms),
        "--spider.circle-number",
        str(circles),
        "--spider.space-radius",
        f"{radius:.1f}",
    )


def _random(iterations: int, min_dist: float, max_dist: float) -> tuple[str, ...]:
    return (
        "--rand",
        "--rand.iterations",
        str(iterations),
        "--rand.min-distance",
        f"{min_dist:.1f}",
        "--rand.max-distance",
        f"{max_dist:.1f}",
        "--rand.min-angle",
        "60",
    )


EVAL_TOWN = "town_eval"

TOWN_PRESETS: dict[str, TownPreset] = {
    p.name: p
    for p in (
        TownPreset("town_grid", _grid(4, 4, 100.0), lanes=1, lane_width_m=3.5, seed=101, relief_m=5.0),
        TownPreset("town_grid_wide", _grid(4, 3, 120.0), lanes=2, lane_width_m=3.6, seed=102, relief_m=6.0),
        TownPreset(
            "town_grid_mixed",
            _grid(5, 4, 90.0),
            lanes=3,
            lane_width_m=3.2,
            random_lane_number=True,
            junction_type="priority",
            speed_mps=11.11,
            seed=103,
            relief_m=4.0,
        ),
        TownPreset("town_spider", _spider(5, 3, 80.0), lanes=2, lane_width_m=3.4, seed=104, relief_m=6.0),
        TownPreset(
            "town_spider_priority",
            _spider(6, 2, 100.0),
            lanes=1,
            lane_width_m=3.8,
            junction_type="priority",
            seed=105,
            relief_m=7.0,
        ),
        TownPreset("town_random", _random(40, 80.0, 160.0), lanes=2, lane_width_m=3.5, seed=106, relief_m=6.0),
        TownPreset(
            "town_random_priority",
            _random(35, 70.0, 140.0),
            lanes=1,
            lane_width_m=3.3,
            junction_type="priority",
            speed_mps=11.11,
            seed=107,
            relief_m=5.0,
        ),
        TownPreset("town_boulevard", _grid(3, 5, 140.0), lanes=3, lane_width_m=3.7, seed=108, relief_m=4.0),
        # held out: never in the training split (like CARLA's Town05)
        TownPreset(
            EVAL_TOWN,
            (
                "--rand",
                "--rand.grid",
                "--rand.iterations",
                "45",
                "--rand.min-distance",
                "110",
                "--rand.connectivity",
                "0.9",
            ),
            lanes=2,
            lane_width_m=3.5,
            random_lane_number=True,
            seed=505,
            relief_m=6.0,
        ),
    )
}
TRAIN_TOWNS: tuple[str, ...] = tuple(name for name in TOWN_PRESETS if name != EVAL_TOWN)


_CACHE_DIR: Path | None = None


def _default_cache_dir() -> Path:
    global _CACHE_DIR
    if _CACHE_DIR is None:
        _CACHE_DIR = Path(tempfile.mkdtemp(prefix="simtown-nets-"))
        atexit.register(shutil.rmtree, _CACHE_DIR, True)
    return _CACHE_DIR


def build_network(preset: TownPreset, out_dir: str | os.PathLike[str] | None = None) -> Path:
    """Run ``netgenerate`` for ``preset`` into ``out_dir`` (default ``network_cache_dir()``), atomically; reused
    when already built: the file name hashes the arguments and the SUMO version."""
    args = preset.netgenerate_args()
    digest = hashlib.sha1("\0".join([*args, sumo_version()]).encode()).hexdigest()[:10]
    out = Path(out_dir if out_dir is not None else network_cache_dir()) / f"{preset.name}-{digest}.net.xml"
    if out.is_file():
        return out
    run_network_tool(
        [str(sumo_binary("netgenerate")), *args, "--no-warnings", "--output-file"],
        out,
        f"netgenerate (town {preset.name!r})",
    )
    return out


@dataclass
class Town:
    """A road network on a terrain, with lifted lane geometry."""

    name: str
    net_file: Path
    net: Any  # sumolib.net.Net
    terrain: Terrain
    lanes: dict[str, LaneShape] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.lanes:
            self.lanes = lift_lanes(self.net, self.terrain)

    def lift(self, x: Any, y: Any, z_sumo: Any = 0.0) -> NDArray[np.float64]:
        """World z of SUMO points: terrain height plus the network's own z (metres)."""
        return lift_onto(self.terrain, x, y, z_sumo)

    def vehicle_lanes(self) -> list[LaneShape]:
        return [lane for lane in self.lanes.values() if lane.kind == "vehicle"]

    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of all lane geometry (metres)."""
        pts = np.concatenate([lane.centre[:, :2] for lane in self.lanes.values()])
        return float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max())


def _read_net(path: Path) -> Any:
    """The SUMO network in ``path``; ``ValueError`` naming the file when it is not one (not XML, not a network)."""
    import xml.sax

    try:
        return sumolib.net.readNet(str(path), withInternal=True, withPedestrianConnections=True)
    except xml.sax.SAXException as err:
        raise ValueError(f"{path}: not a SUMO network file ({err.getMessage()})") from err


def load_town(name: str, cache_dir: str | os.PathLike[str] | None = None) -> Town:
    """The preset town ``name`` (see ``TOWN_PRESETS``), its network built by ``build_network`` into ``cache_dir``
    (default: the machine's ``network_cache_dir()``) or reused from there."""
    if name not in TOWN_PRESETS:
        raise ValueError(f"unknown town {name!r}; known towns: {', '.join(TOWN_PRESETS)}")
    preset = TOWN_PRESETS[name]
    return _town(name, build_network(preset, cache_dir), Terrain.rolling(preset.seed, relief_m=preset.relief_m))


def _town(name: str, net_file: Path, terrain: Terrain) -> Town:
    """The town of the network in ``net_file`` on ``terrain``, its lifted lanes from the machine's cache."""
    net = _read_net(net_file)
    return Town(name, net_file, net, terrain, lifted_lanes(name, net_file, net, terrain))


def load_network_town(
    net_file: str | os.PathLike[str],
    name: str | None = None,
    terrain: Terrain | None = None,
    guess_traffic_lights: bool = False,
    work_dir: str | os.PathLike[str] | None = None,
) -> Town:
    """Use any SUMO network as a town (its lane z is kept; terrain flat unless given).

    With ``guess_traffic_lights`` the network is first rewritten by
    ``netconvert --tls.guess`` into ``work_dir`` (the original is never
    modified), for networks such as CARLA's that ship without light programs.
    """
    path = Path(net_file)
    if not path.is_file():
        raise ValueError(f"net_file: {path} does not exist")
    if guess_traffic_lights:
        out_dir = Path(work_dir) if work_dir is not None else _default_cache_dir()
        out = out_dir / f"{path.stem}-tls.net.xml"
        if not out.is_file():
            cmd = [str(sumo_binary("netconvert")), "-s", str(path), "--tls.guess", "--tls.guess.threshold", "0"]
            run_network_tool([*cmd, "--no-warnings", "-o"], out, f"netconvert --tls.guess for {path}")
        path = out
    town_name = name or Path(net_file).name.removesuffix(".net.xml")
    return _town(town_name, path, terrain if terrain is not None else Terrain.flat())


def load_opendrive_town(
    xodr: str | os.PathLike[str],
    cache_dir: str | os.PathLike[str] | None = None,
    work_dir: str | os.PathLike[str] | None = None,
) -> Town:
    """A town on the OpenDRIVE map ``xodr`` (named after the file's stem, e.g. ``Town02``; flat terrain, the
    map's own z kept): ``convert_opendrive`` into ``cache_dir``, then light programs guessed into ``work_dir``
    only when the map has no signals (``load_network_town``). ``ValueError`` when it has no driving lane."""
    net_file = convert_opendrive(xodr, cache_dir)
    name = Path(xodr).stem
    town = load_network_town(net_file, name=name)
    if not any(lane.kind == "vehicle" and not lane.internal for lane in town.lanes.values()):
        raise ValueError(f"{xodr}: the converted network has no lane for cars")
    if not town.net.getTrafficLights():
        town = load_network_town(net_file, name=name, guess_traffic_lights=True, work_dir=work_dir)
    return town
