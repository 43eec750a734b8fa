"""SUMO lanes lifted to 3-D: ``LaneShape`` and ``lift_lanes`` (a network's lanes densified onto a terrain).

The lowest layer of a town's geometry: ``towns.Town`` holds these shapes, ``lane_store`` caches them.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.polyline import cumulative_length
from lfp_lightning.simtown.terrain import Terrain

__all__ = ["LANE_STEP_M", "LaneShape", "lift_lanes", "lift_onto"]

LANE_STEP_M = 1.0  # densified centre-line spacing


@dataclass
class LaneShape:
    """One SUMO lane, lifted to 3-D (world frame, metres)."""

    lane_id: str
    edge_id: str
    index: int  # lane index within its edge (0 = rightmost)
    kind: str  # "vehicle", "sidewalk", "crossing", "walkingarea"
    internal: bool  # inside a junction
    width: float
    speed: float  # m/s limit
    centre: NDArray[np.float64]  # [M, 3] densified to <= LANE_STEP_M
    arc: NDArray[np.float64]  # [M] cumulative arc length (planar)
    sumo_length: float  # SUMO's lane length (lane positions run 0..sumo_length)

    def position_at(self, lane_pos: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """World points at SUMO lane positions (scaled to the densified arc)."""
        s = np.asarray(lane_pos, dtype=np.float64) * (self.arc[-1] / max(self.sumo_length, 1e-6))
        return np.stack([np.interp(s, self.arc, self.centre[:, k]) for k in range(3)], axis=-1)


def _densify(shape: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    parts = [shape[:1]]
    for a, b in itertools.pairwise(shape):
        n = max(1, int(np.ceil(np.linalg.norm(b[:2] - a[:2]) / step)))
        t = np.arange(1, n + 1)[:, None] / n
        parts.append(a + t * (b - a))
    return np.concatenate(parts, axis=0)


def _lane_kind(edge_function: str, lane: Any) -> str:
    if edge_function in ("crossing", "walkingarea"):
        return str(edge_function)
    if lane.allows("passenger"):
        return "vehicle"
    if lane.allows("pedestrian"):
        return "sidewalk"
    return "other"


def lift_onto(terrain: Terrain, x: Any, y: Any, z_sumo: Any = 0.0) -> NDArray[np.float64]:
    """World z of SUMO points on ``terrain``: its height plus the network's own z (metres)."""
    return terrain.height(x, y) + np.asarray(z_sumo, dtype=np.float64)


def lift_lanes(net: Any, terrain: Terrain) -> dict[str, LaneShape]:
    """Every lane of the SUMO network ``net`` with two or more points, densified and lifted onto ``terrain``,
    in the network's edge order (``lane_store.lifted_lanes`` caches the result once a machine)."""
    lanes: dict[str, LaneShape] = {}
    for edge in net.getEdges(withInternal=True):
        function = edge.getFunction()
        for lane in edge.getLanes():
            shape = np.asarray(lane.getShape3D(), dtype=np.float64)
            if shape.shape[0] < 2:
                continue
            dense = _densify(shape, LANE_STEP_M)
            steps = np.linalg.norm(np.diff(dense[:, :2], axis=0), axis=1)
            keep = np.concatenate([[True], steps > 1e-6])
            dense = dense[keep]
            if dense.shape[0] < 2:
                continue
            dense[:, 2] = lift_onto(terrain, dense[:, 0], dense[:, 1], dense[:, 2])
            arc = cumulative_length(dense)
            lanes[lane.getID()] = LaneShape(
                lane_id=lane.getID(),
                edge_id=edge.getID(),
                index=lane.getIndex(),
                kind=_lane_kind(function, lane),
                internal=function == "internal",
                width=float(lane.getWidth()),
                speed=float(lane.getSpeed()),
                centre=dense,
                arc=arc,
                sumo_length=float(lane.getLength()),
            )
    return lanes
