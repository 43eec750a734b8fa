"""Where a lane's own signal head appears in a camera as the ego approaches its stop line (pinhole geometry).

For each signalised lane (``world_mesh.traffic_light_mounts``) and each bumper-to-stop-line distance ``d`` (m),
the ego stands on the lane's centre line with its front bumper ``d`` before the line (the lane's end), heading
along the lane there, on the road (``pose_matrix``: yaw only). Its head's three lamps (``actor_shapes``) are
projected into a camera of the rig; a lamp is *in view* when all eight corners of its box lie in front of the
camera and inside the image, and its *size* is the smaller side, in pixels, of the box's projected bounding
rectangle. Occlusion by other objects is not modelled (``tests/simtown`` renders a few frames for that).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.ego import EGO_SIZE
from lfp_lightning.data.rig import CameraSpec
from lfp_lightning.simtown.actor_shapes import light_head_boxes
from lfp_lightning.simtown.scene import LightHead, pose_matrix
from lfp_lightning.simtown.towns import Town
from lfp_lightning.simtown.world_mesh import LightMount

__all__ = ["LampView", "ego_pose_before_stop_line", "lamp_views"]


@dataclass(frozen=True)
class LampView:
    """One lane's head seen from ``distance_m`` before its stop line: ``None`` fields where the lane is too short."""

    lane_id: str
    distance_m: float
    in_view: bool | None  # every lamp of the head inside the image, in front of the camera
    min_size_px: float | None  # the smallest lamp's smaller projected side, pixels
    range_m: float | None  # camera-to-head-centre distance, metres


def ego_pose_before_stop_line(town: Town, lane_id: str, distance_m: float) -> NDArray[np.float64] | None:
    """``[4, 4]`` ego-to-world with the front bumper ``distance_m`` before the end of ``lane_id``; None when the lane
    is shorter than that plus half the ego's length."""
    lane = town.lanes[lane_id]
    arc = float(lane.arc[-1]) - distance_m - EGO_SIZE[0] / 2.0
    if arc < 0.0:
        return None
    centre = np.array([np.interp(arc, lane.arc, lane.centre[:, k]) for k in range(3)])
    ahead = np.array([np.interp(min(arc + 1.0, float(lane.arc[-1])), lane.arc, lane.centre[:, k]) for k in range(2)])
    behind = np.array([np.interp(max(arc - 1.0, 0.0), lane.arc, lane.centre[:, k]) for k in range(2)])
    yaw = math.atan2(ahead[1] - behind[1], ahead[0] - behind[0])
    return pose_matrix(float(centre[0]), float(centre[1]), float(centre[2]), yaw)


def _project(camera: CameraSpec, ego_to_world: NDArray[np.float64], corners: NDArray[np.float64]) -> NDArray:
    """World points ``[..., 3]`` -> ``[..., 3]`` (u px, v px, depth m) in ``camera`` on an ego at ``ego_to_world``."""
    world_to_camera = np.linalg.inv(ego_to_world @ camera.extrinsics)
    local = corners @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    depth = local[..., 2]
    pixels = local @ camera.intrinsics.T
    safe = np.where(depth > 1e-6, depth, 1e-6)
    return np.stack([pixels[..., 0] / safe, pixels[..., 1] / safe, depth], axis=-1)


def lamp_views(
    town: Town, mounts: Sequence[LightMount], camera: CameraSpec, distances_m: Sequence[float]
) -> list[LampView]:
    """A ``LampView`` per mount and distance (mount-major order)."""
    views = []
    for mount in mounts:
        head = LightHead(mount.position, mount.yaw, 0)
        lamps = light_head_boxes([head], lamps=True)  # [3, 8, 3]
        for distance in distances_m:
            pose = ego_pose_before_stop_line(town, mount.lane_id, float(distance))
            if pose is None:
                views.append(LampView(mount.lane_id, float(distance), None, None, None))
                continue
            uvz = _project(camera, pose, lamps)
            inside = (
                (uvz[..., 2] > 0.0)
                & (uvz[..., 0] >= 0.0)
                & (uvz[..., 0] <= camera.width)
                & (uvz[..., 1] >= 0.0)
                & (uvz[..., 1] <= camera.height)
            )
            sides = np.minimum(np.ptp(uvz[..., 0], axis=1), np.ptp(uvz[..., 1], axis=1))
            centre = np.linalg.inv(pose @ camera.extrinsics) @ np.append(mount.position, 1.0)
            views.append(
                LampView(
                    mount.lane_id,
                    float(distance),
                    bool(inside.all()),
                    float(sides.min()) if (uvz[..., 2] > 0.0).all() else 0.0,
                    float(np.linalg.norm(centre[:3])),
                )
            )
    return views
