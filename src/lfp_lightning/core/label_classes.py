"""The two label enumerations, ``Signal`` and ``Agent`` (torch-free).

They live apart from ``lfp_lightning.core.structures`` (which re-exports them)
so that SimTown's workers, which write labels but never a tensor, do not
import torch.
"""

from __future__ import annotations

import enum

__all__ = ["Agent", "Signal"]


class Signal(enum.IntEnum):
    """Traffic-signal state governing the ego lane ahead."""

    NONE = 0
    GREEN = 1
    YELLOW = 2
    RED = 3


class Agent(enum.IntEnum):
    """Kind of agent occupying a lane point (``DrivingLabels.occ_agent``)."""

    NONE = 0
    VEHICLE = 1
    PEDESTRIAN = 2
