"""What SimTown's labels are made with: ``LabelConfig`` and the station placements (``StationPlacement``).

Kept apart from ``labels`` (which makes the labels) so that ``ego_plan``, which ``labels`` uses, can read the
configuration without importing its user.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.polyline import cumulative_length, project_to_polyline
from lfp_lightning.data.format import BevRange

__all__ = ["EqualArcStations", "LabelConfig", "NearestPointStations", "StationPlacement", "station_placement_from_json"]


Polyline = NDArray[np.float64]


class StationPlacement:
    """Chooses the stretch of a lane piece that its ``P`` stations cover, in station order.

    ``stretch(world [M, 3], arc [M], ego_xy [2], count)`` takes a piece's
    world centre line with its planar lane arc (metres, increasing in the
    lane's travel direction) and returns the centre line and arc of the
    stretch to sample, ordered from the first station to the last; the
    stations are then spaced equally in 3-D arc length over it.
    """

    def stretch(
        self, world: Polyline, arc: Polyline, ego_xy: Polyline, count: int
    ) -> tuple[Polyline, Polyline]:  # pragma: no cover - interface
        raise NotImplementedError

    def to_json(self) -> dict[str, Any]:
        """Plain-data description stored with the dataset (``station_placement_from_json`` reads it back)."""
        raise NotImplementedError


@dataclass(frozen=True)
class EqualArcStations(StationPlacement):
    """The whole piece, from the end nearer the ego: the station spacing is the piece length / (P − 1).

    Where the BEV box cuts a lane decides its spacing, so the same road gives
    points metres apart along the lane from one frame to the next.
    """

    def stretch(self, world: Polyline, arc: Polyline, ego_xy: Polyline, count: int) -> tuple[Polyline, Polyline]:
        if np.linalg.norm(world[-1, :2] - ego_xy) < np.linalg.norm(world[0, :2] - ego_xy):
            return world[::-1], arc[::-1]
        return world, arc

    def to_json(self) -> dict[str, Any]:
        return {"kind": "equal_arc"}


@dataclass(frozen=True)
class NearestPointStations(StationPlacement):
    """Stations every ``spacing_m`` metres from the piece's point nearest the ego.

    They run in the lane's travel direction, unless less than half the reach
    ``(P − 1) · spacing_m`` lies that way and more lies the other way (a lane
    that ends beside or behind the ego), then against it. Where the piece ends
    before the reach, the stations cover what there is at equal spacing. The
    first station of the ego's own lane is under the ego, and a station index
    means the same distance ahead in every frame.
    """

    spacing_m: float = 4.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.spacing_m) and self.spacing_m > 0):
            raise ValueError(f"NearestPointStations: spacing_m must be a finite number > 0, got {self.spacing_m}")

    def stretch(self, world: Polyline, arc: Polyline, ego_xy: Polyline, count: int) -> tuple[Polyline, Polyline]:
        reach = (count - 1) * self.spacing_m
        planar = cumulative_length(world)  # along the piece, travel direction
        _, (near,) = project_to_polyline(np.asarray(ego_xy, dtype=np.float64)[None], world)
        ahead, behind = planar[-1] - near, near
        forward = ahead >= min(reach / 2, behind)
        end = near + reach if forward else near - reach
        lo, hi = (near, min(end, planar[-1])) if forward else (max(end, 0.0), near)
        if hi - lo < 1e-3:  # a piece of zero length beyond the nearest point: take the whole piece
            lo, hi = 0.0, planar[-1]
        inside = (planar > lo) & (planar < hi)
        s = np.concatenate([[lo], planar[inside], [hi]])
        cols = [np.interp(s, planar, world[:, k]) for k in range(world.shape[1])]
        part, part_arc = np.stack(cols, axis=1), np.interp(s, planar, arc)
        return (part, part_arc) if forward else (part[::-1], part_arc[::-1])

    def to_json(self) -> dict[str, Any]:
        return {"kind": "nearest_point", "spacing_m": self.spacing_m}


def station_placement_from_json(data: dict[str, Any] | None) -> StationPlacement:
    """The placement a dataset records (``None``: ``EqualArcStations``, what datasets before it used)."""
    if data is None or data.get("kind") == "equal_arc":
        return EqualArcStations()
    if data.get("kind") == "nearest_point":
        return NearestPointStations(float(data["spacing_m"]))
    raise ValueError(f"station placement: unknown kind {data.get('kind')!r}; known: 'equal_arc', 'nearest_point'")


@dataclass(frozen=True)
class LabelConfig:
    n_lanes: int = 12  # N_d
    n_points: int = 20  # N_p (two edges of N_p / 2)
    bev: BevRange = field(default_factory=BevRange)
    stations: StationPlacement = field(default_factory=NearestPointStations)
    min_piece_m: float = 2.0
    plan_horizon_m: float = 120.0
    lane_change_m: float = 15.0
    waypoint_spacing_m: float = 40.0
    waypoint_min_ahead_m: float = 10.0
    direction_max_deg: float = 60.0

    def __post_init__(self) -> None:
        if self.n_lanes <= 0 or self.n_points < 4 or self.n_points % 2:
            raise ValueError(
                f"LabelConfig: need n_lanes > 0 and an even n_points >= 4, got {self.n_lanes}, {self.n_points}"
            )
