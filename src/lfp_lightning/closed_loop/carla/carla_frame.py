"""CARLA world ↔ SUMO network coordinates (metres) with the network's ``netOffset``.

CARLA's world is left-handed (y to the right); CARLA ``(x, y)`` is SUMO
``(x + off_x, −y + off_y)``, z unchanged.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lfp_lightning.simtown.towns import Town

__all__ = ["carla_to_sumo", "net_offset", "sumo_to_carla"]


def carla_to_sumo(points: ArrayLike, net_offset: tuple[float, float]) -> NDArray[np.float64]:
    """CARLA world ``[..., 2|3]`` (left-handed: y to the right) → SUMO network frame (z kept)."""
    array = np.array(points, dtype=np.float64)
    array[..., 0] = array[..., 0] + net_offset[0]
    array[..., 1] = -array[..., 1] + net_offset[1]
    return array


def sumo_to_carla(points: ArrayLike, net_offset: tuple[float, float]) -> NDArray[np.float64]:
    """Inverse of ``carla_to_sumo``."""
    array = np.array(points, dtype=np.float64)
    array[..., 0] = array[..., 0] - net_offset[0]
    array[..., 1] = -(array[..., 1] - net_offset[1])
    return array


def net_offset(town: Town) -> tuple[float, float]:
    """The network's ``netOffset`` ``(x, y)`` metres: SUMO frame = CARLA-aligned frame + offset."""
    offset = town.net.getLocationOffset()
    return float(offset[0]), float(offset[1])
