"""Bird's-eye view of one closed-loop step: town lanes, route, actors, the ego and its planned path.

Image ``[size_px, size_px, 3]`` uint8 RGB, ego-centred and heading up: the
ego's footprint centre is at pixel ``(size_px / 2, size_px / 2)`` (column,
row), its forward axis (ego +x) points up (decreasing row) and its left
(ego +y) points left (decreasing column). One metre is
``size_px / (2 * range_m)`` pixels (320 px / 40 m: 4 px/m), so the image
shows ``range_m`` metres from the ego to each edge. An ego-frame point
``(x, y)`` is drawn at column ``size_px/2 − y·scale``, row
``size_px/2 − x·scale`` (``ego_to_pixels``).

Frames: ``ego_xy`` / ``ego_yaw`` and ``route_xy`` are in the agent world
(right-handed, CARLA-aligned: SUMO frame − netOffset; what
``ego_pose_from_carla`` returns); actors (``ActorBox``, SUMO frame) are
shifted by ``actor_offset`` (``WorldView.offset``); ``LaneIndex`` converts the
town's lanes (SUMO frame) once with the town's netOffset; the plan's path is in
the ego frame (x forward, y left, metres).

Drawing order and colours (module constants): background, lane surfaces
(vehicle lanes ``LANE_COLOR``, sidewalks / crossings / walking areas
``WALK_COLOR``) and centre lines of the vehicle lanes outside junctions
(``CENTRE_COLOR``), the route (``ROUTE_COLOR`` polyline), pedestrians
(``PEDESTRIAN_COLOR`` discs, at least 2 px in radius) and vehicles
(``VEHICLE_COLOR`` rotated footprints), the ego box (``EGO_COLOR``), then the plan: a ``PLAN_COLOR``
polyline with a dot per point, ``OCCUPIED_COLOR`` dots where the point is
occupied.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PIL import Image, ImageDraw

from lfp_lightning.closed_loop.carla.carla_frame import net_offset
from lfp_lightning.core.ego import EGO_SIZE
from lfp_lightning.core.label_classes import Agent
from lfp_lightning.simtown.scene import ActorBox
from lfp_lightning.simtown.towns import Town

__all__ = [
    "BACKGROUND",
    "CENTRE_COLOR",
    "EGO_COLOR",
    "LANE_COLOR",
    "OCCUPIED_COLOR",
    "PEDESTRIAN_COLOR",
    "PLAN_COLOR",
    "ROUTE_COLOR",
    "VEHICLE_COLOR",
    "WALK_COLOR",
    "LaneIndex",
    "ego_to_pixels",
    "render_bev",
]

BACKGROUND = (24, 26, 28)
LANE_COLOR = (72, 72, 72)
WALK_COLOR = (105, 105, 100)
CENTRE_COLOR = (150, 150, 150)
ROUTE_COLOR = (60, 110, 255)
VEHICLE_COLOR = (255, 170, 0)
PEDESTRIAN_COLOR = (230, 60, 230)
EGO_COLOR = (255, 255, 255)
PLAN_COLOR = (0, 220, 0)
OCCUPIED_COLOR = (255, 0, 0)

_ToPixels = Callable[[NDArray[np.float64]], NDArray[np.float64]]  # agent world [..., 2] m -> pixels


class LaneIndex:
    """The town's lanes in the agent world (SUMO − netOffset), with per-lane bounding boxes for range queries.

    Args:
        town: the SimTown town; its lanes are converted once.
        offset: agent world = SUMO frame − ``offset``; the town's netOffset by default.
    """

    def __init__(self, town: Town, offset: tuple[float, float] | None = None) -> None:
        shift = np.asarray(net_offset(town) if offset is None else offset, dtype=np.float64)
        self.points: list[NDArray[np.float64]] = []  # per lane [M, 2] centre line, agent world metres
        self.outlines: list[NDArray[np.float64]] = []  # per lane [P, 2] surface polygon, agent world metres
        self.widths: list[float] = []
        self.kinds: list[str] = []
        self.internal: list[bool] = []
        boxes = []
        for lane in town.lanes.values():
            if lane.kind == "other":
                continue
            xy = lane.centre[:, :2] - shift
            self.points.append(xy)
            self.outlines.append(xy if lane.kind == "walkingarea" else _ribbon(xy, lane.width / 2.0))
            self.widths.append(float(lane.width))
            self.kinds.append(lane.kind)
            self.internal.append(bool(lane.internal))
            half = lane.width / 2.0
            boxes.append([*(xy.min(axis=0) - half), *(xy.max(axis=0) + half)])
        self.boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)  # [L, 4] xmin, ymin, xmax, ymax

    def __len__(self) -> int:
        return len(self.points)

    def near(self, xy: ArrayLike, radius: float) -> NDArray[np.int64]:
        """Indices of the lanes whose bounding box reaches within ``radius`` metres (per axis) of ``xy``."""
        x, y = (float(v) for v in np.asarray(xy, dtype=np.float64)[:2])
        b = self.boxes
        hit = (b[:, 0] <= x + radius) & (b[:, 2] >= x - radius) & (b[:, 1] <= y + radius) & (b[:, 3] >= y - radius)
        return np.flatnonzero(hit)


def _ribbon(xy: NDArray[np.float64], half_width: float) -> NDArray[np.float64]:
    """Polygon ``[2M, 2]`` of a polyline ``[M, 2]`` widened by ``half_width`` to each side (vertex normals)."""
    tangent = np.gradient(xy, axis=0) if len(xy) > 2 else np.repeat(xy[1:2] - xy[:1], len(xy), axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1) * half_width
    return np.concatenate([xy + normal, (xy - normal)[::-1]])


def ego_to_pixels(points_ego: ArrayLike, size_px: int, range_m: float) -> NDArray[np.float64]:
    """Ego-frame points ``[..., 2]`` (x forward, y left, metres) → pixel ``[..., 2]`` (column, row)."""
    p = np.asarray(points_ego, dtype=np.float64)
    scale = size_px / (2.0 * range_m)
    centre = size_px / 2.0
    return np.stack([centre - p[..., 1] * scale, centre - p[..., 0] * scale], axis=-1)


def _world_to_ego(points: NDArray[np.float64], ego_xy: NDArray[np.float64], ego_yaw: float) -> NDArray[np.float64]:
    c, s = math.cos(ego_yaw), math.sin(ego_yaw)
    d = points[..., :2] - ego_xy
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def _as_numpy(value: Any) -> NDArray[Any]:
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.asarray(value)


def _xy_list(pixels: NDArray[np.float64]) -> list[float]:
    """Flat ``[u0, v0, u1, v1, ...]`` (what ImageDraw takes fastest)."""
    return list(pixels.reshape(-1).tolist())


def render_bev(
    ego_xy: ArrayLike,
    ego_yaw: float,
    *,
    actors: Sequence[ActorBox] = (),
    actor_offset: tuple[float, float] = (0.0, 0.0),
    route_xy: ArrayLike | None = None,
    lanes: LaneIndex | None = None,
    plan: Any | None = None,
    size_px: int = 320,
    range_m: float = 40.0,
    ego_size: tuple[float, float] = (EGO_SIZE[0], EGO_SIZE[1]),
) -> NDArray[np.uint8]:
    """Ego-centred, heading-up bird's-eye view ``[size_px, size_px, 3]`` uint8 (scale and frames: module docstring).

    Args:
        ego_xy: ego footprint centre ``[2]``, agent world metres.
        ego_yaw: ego heading, radians CCW from world +x.
        actors: other vehicles / pedestrians (SUMO frame), drawn as rotated footprints.
        actor_offset: agent world = actor frame − ``actor_offset`` (``WorldView.offset``).
        route_xy: the route ``[N, 2]`` (agent world metres), drawn as a polyline.
        lanes: a ``LaneIndex`` of the town; lanes near the ego are drawn.
        plan: a ``PlannedPath`` (or anything with ``path [K, 2|3]`` and ``occupied [K]``, ego frame).
        size_px: image side in pixels.
        range_m: metres from the ego to each image edge.
        ego_size: ego (length, width) metres.
    """
    if size_px <= 0 or not range_m > 0:
        raise ValueError(f"render_bev: size_px and range_m must be positive, got {size_px}, {range_m}")
    centre = np.asarray(ego_xy, dtype=np.float64).reshape(-1)
    if centre.shape[0] < 2 or not (np.isfinite(centre[:2]).all() and math.isfinite(ego_yaw)):
        raise ValueError(f"render_bev: ego pose must be a finite [2] position and yaw, got {ego_xy!r}, {ego_yaw}")
    centre = centre[:2]
    scale = size_px / (2.0 * range_m)
    reach = range_m * math.sqrt(2.0)  # the image's corners
    image = Image.new("RGB", (size_px, size_px), BACKGROUND)
    draw = ImageDraw.Draw(image)

    def to_px(world: NDArray[np.float64]) -> NDArray[np.float64]:
        return ego_to_pixels(_world_to_ego(world, centre, ego_yaw), size_px, range_m)

    if lanes is not None and len(lanes):
        _draw_lanes(draw, to_px, lanes, lanes.near(centre, reach))
    if route_xy is not None:
        route = np.asarray(route_xy, dtype=np.float64).reshape(-1, 2)
        if len(route) >= 2:
            draw.line(_xy_list(to_px(route)), fill=ROUTE_COLOR, width=max(2, round(0.6 * scale)))
    _draw_actors(draw, to_px, actors, np.asarray(actor_offset, dtype=np.float64), centre, reach, scale)
    _draw_ego(draw, ego_size, size_px, range_m)
    if plan is not None:
        _draw_plan(draw, plan, size_px, range_m)
    return np.asarray(image, dtype=np.uint8)


def _draw_lanes(draw: ImageDraw.ImageDraw, to_px: _ToPixels, lanes: LaneIndex, picked: NDArray[np.int64]) -> None:
    """Lane surfaces of the ``picked`` lanes (walkways below roads), then the centre lines of normal vehicle lanes."""
    order = sorted(picked.tolist(), key=lambda i: lanes.kinds[i] == "vehicle")  # walkways below roads
    for i in order:
        outline = lanes.outlines[i]
        if len(outline) >= 3:
            draw.polygon(_xy_list(to_px(outline)), fill=LANE_COLOR if lanes.kinds[i] == "vehicle" else WALK_COLOR)
    for i in picked.tolist():
        if lanes.kinds[i] == "vehicle" and not lanes.internal[i]:
            draw.line(_xy_list(to_px(lanes.points[i])), fill=CENTRE_COLOR, width=1)


def _draw_actors(
    draw: ImageDraw.ImageDraw,
    to_px: _ToPixels,
    actors: Sequence[ActorBox],
    offset: NDArray[np.float64],
    centre: NDArray[np.float64],
    reach: float,
    scale: float,
) -> None:
    """Actors within ``reach`` metres of ``centre``: pedestrians as discs, vehicles as rotated footprints."""
    for actor in actors:
        if np.hypot(*(actor.center[:2] - offset - centre)) > reach + float(np.hypot(*actor.size[:2])):
            continue
        if actor.kind == int(Agent.PEDESTRIAN):  # at least a few pixels across, so walkers stay visible
            (u, v), r = to_px(actor.center[:2] - offset), max(2.0, 0.5 * float(max(actor.size[:2])) * scale)
            draw.ellipse((u - r, v - r, u + r, v + r), fill=PEDESTRIAN_COLOR)
        else:
            draw.polygon(_xy_list(to_px(actor.footprint() - offset)), fill=VEHICLE_COLOR)


def _draw_ego(draw: ImageDraw.ImageDraw, ego_size: tuple[float, float], size_px: int, range_m: float) -> None:
    """The ego's box outline (length, width metres) and a nose line marking its front."""
    half_l, half_w = ego_size[0] / 2.0, ego_size[1] / 2.0
    ego_box = np.array([[half_l, half_w], [-half_l, half_w], [-half_l, -half_w], [half_l, -half_w]])
    draw.polygon(_xy_list(ego_to_pixels(ego_box, size_px, range_m)), outline=EGO_COLOR, width=2)
    nose = ego_to_pixels(np.array([[half_l, 0.0], [half_l - min(1.0, half_l), 0.0]]), size_px, range_m)
    draw.line(_xy_list(nose), fill=EGO_COLOR, width=2)


def _draw_plan(draw: ImageDraw.ImageDraw, plan: Any, size_px: int, range_m: float) -> None:
    """The plan's path (ego frame) as a polyline with a dot per point, red where the point is occupied."""
    path = _as_numpy(plan.path).astype(np.float64)
    occupied = _as_numpy(plan.occupied).astype(bool).reshape(-1)
    if path.ndim != 2 or path.shape[1] < 2 or occupied.shape[0] != path.shape[0]:
        raise ValueError(
            f"render_bev: plan needs path [K, 2|3] and occupied [K], got {list(path.shape)} / {list(occupied.shape)}"
        )
    path = path[:, :2]
    px = ego_to_pixels(path, size_px, range_m)
    if len(px) >= 2:
        draw.line(_xy_list(px), fill=PLAN_COLOR, width=1)
    r = max(1.5, 0.4 * size_px / (2.0 * range_m))
    for (u, v), occ in zip(px.tolist(), occupied.tolist(), strict=True):
        draw.ellipse((u - r, v - r, u + r, v + r), fill=OCCUPIED_COLOR if occ else PLAN_COLOR)
