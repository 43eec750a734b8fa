"""Frames from perturbed ego poses, with labels exact for the perturbed pose (covariate-shift data).

An expert that always drives on the lane centre never shows a learner what
the world looks like a metre off it, so a model that drifts in the closed
loop meets inputs it was never trained on. Following the shift and rotation
augmentation of TransFuser++ (Jaeger et al., "Hidden Biases of End-to-End
Driving Models", ICCV 2023), SimTown can render a frame from a pose moved
sideways and turned from the expert's, and build every label (lanes, plan,
target point) in that moved frame. The lane labels then show the ego off
centre and the plan leading back to the lane, which is what a model has to
predict to recover. SUMO keeps driving the unperturbed expert; only the
frame's viewpoint moves.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lfp_lightning.simtown.scene import SceneSnapshot, pose_matrix

__all__ = ["PosePerturbation", "perturb_snapshot"]


@dataclass(frozen=True)
class PosePerturbation:
    """With probability ``probability`` a frame's pose moves ``U(−lateral_m, lateral_m)`` metres to the left
    (ego y) and turns ``U(−yaw_deg, yaw_deg)`` degrees about the vertical axis; other frames stay as driven."""

    probability: float = 0.5
    lateral_m: float = 1.0
    yaw_deg: float = 10.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"pose perturbation: probability must lie in [0, 1], got {self.probability}")
        for name in ("lateral_m", "yaw_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"pose perturbation: {name} must be a finite number >= 0, got {value}")

    def draw(self, rng: np.random.Generator) -> tuple[float, float]:
        """``(lateral metres, yaw degrees)`` of one frame; ``(0, 0)`` for an unperturbed frame."""
        if rng.random() >= self.probability:
            return 0.0, 0.0
        return float(rng.uniform(-self.lateral_m, self.lateral_m)), float(rng.uniform(-self.yaw_deg, self.yaw_deg))

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def perturb_snapshot(snapshot: SceneSnapshot, lateral_m: float, yaw_deg: float, height: Any) -> SceneSnapshot:
    """``snapshot`` seen from the ego pose moved ``lateral_m`` to its left and turned ``yaw_deg`` (CCW).

    ``height(x, y)`` is the terrain height (``Town.lift``): the moved ego frame
    sits on the ground under its new origin, as every ego frame does.
    """
    if lateral_m == 0.0 and yaw_deg == 0.0:
        return snapshot
    pose = snapshot.ego_to_world
    x, y = pose[:2, 3] + lateral_m * pose[:2, 1]
    yaw = math.atan2(pose[1, 0], pose[0, 0]) + math.radians(yaw_deg)
    moved = pose_matrix(float(x), float(y), float(height(x, y)), yaw)
    box = dataclasses.replace(snapshot.ego_box, center=np.array([x, y, snapshot.ego_box.center[2]]), yaw=yaw)
    return dataclasses.replace(snapshot, ego_to_world=moved, ego_box=box)
