"""Hand-made SimTown scenes for the sensor tests: terrain with a cross of magenta roads.

The world is small and analytic so that every expectation can be computed
independently of the renderer and the ray caster: ``surface_height(x, y)``
gives the terrain, roads lie ``ROAD_LIFT`` above it, and lane centre lines
are known in closed form.
"""

from __future__ import annotations

import numpy as np
import trimesh
from numpy.typing import NDArray

from lfp_lightning.core.structures import Agent
from lfp_lightning.simtown.scene import ActorBox, LightHead, SceneSnapshot, StaticMesh, SurfaceClass, pose_matrix
from lfp_lightning.simtown.weather import Weather

ROAD_COLOR = (230, 20, 230)  # magenta: nothing else in the scene has this hue
TERRAIN_COLOR = (70, 140, 60)
ROAD_HALF_WIDTH = 3.5  # two 3.5 m lanes
ROAD_LIFT = 0.03
CROSS_X = 20.0  # the second road runs along y at x = CROSS_X

# Evenly lit, noiseless: pixel colour = albedo, so colours can be classified exactly.
FLAT_LIGHT = Weather(
    "FlatLight", 90.0, 0.0, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.5, 0.6, 0.9), (0.5, 0.6, 0.9), sensor_noise=0.0
)


def surface_height(x: NDArray[np.float64], y: NDArray[np.float64], hilly: bool) -> NDArray[np.float64]:
    """Terrain height (metres): hills of ±3 m over ~150 m, or flat ground."""
    if not hilly:
        return np.zeros_like(np.asarray(x, dtype=np.float64) + np.asarray(y, dtype=np.float64))
    return 2.0 * np.sin(np.asarray(x) / 25.0) + 1.0 * np.cos(np.asarray(y) / 20.0)


def _grid(x_range: tuple[float, float], y_range: tuple[float, float], step: float, lift: float, hilly: bool):
    xs = np.linspace(*x_range, round((x_range[1] - x_range[0]) / step) + 1)
    ys = np.linspace(*y_range, round((y_range[1] - y_range[0]) / step) + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    vertices = np.stack([gx, gy, surface_height(gx, gy, hilly) + lift], axis=-1).reshape(-1, 3)
    index = np.arange(gx.size).reshape(gx.shape)
    a, b, c, d = index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    return vertices, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def road_world(hilly: bool, extent: float = 120.0) -> StaticMesh:
    """Terrain (green) plus a road along x (|y| < 3.5) and one along y (|x - 20| < 3.5), both magenta."""
    parts = [
        (*_grid((-extent, extent), (-extent, extent), 2.0, 0.0, hilly), TERRAIN_COLOR, SurfaceClass.TERRAIN),
        (
            *_grid((-extent, extent), (-ROAD_HALF_WIDTH, ROAD_HALF_WIDTH), 1.0, ROAD_LIFT, hilly),
            ROAD_COLOR,
            SurfaceClass.ROAD,
        ),
        (
            *_grid(
                (CROSS_X - ROAD_HALF_WIDTH, CROSS_X + ROAD_HALF_WIDTH), (-extent, extent), 1.0, 2 * ROAD_LIFT, hilly
            ),
            ROAD_COLOR,
            SurfaceClass.ROAD,
        ),
    ]
    vertices, faces, colors, classes, offset = [], [], [], [], 0
    for v, f, color, cls in parts:
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
        colors.append(np.tile(np.array(color, np.uint8), (len(f), 1)))
        classes.append(np.full(len(f), cls, np.uint8))
    return StaticMesh(
        np.concatenate(vertices).astype(np.float32),
        np.concatenate(faces).astype(np.int32),
        np.concatenate(colors),
        np.concatenate(classes),
    )


def lane_centres_world(
    hilly: bool, spacing: float = 1.0, extent: float = 70.0, shift: float = 0.0
) -> NDArray[np.float64]:
    """GT lane centre points ``[M, 3]`` (world): y = ±1.75 on the x road, x = 20 ± 1.75 on the y road.

    ``shift`` moves every point sideways, away from its road's centre line (``shift > 1.75`` puts the
    points off the road, on the terrain: a negative control).
    """
    s = np.arange(-extent, extent + 1e-9, spacing)
    offset = 1.75 + shift
    lanes = [np.stack([s, np.full_like(s, y)], 1) for y in (-offset, offset)]
    lanes += [np.stack([np.full_like(s, CROSS_X + dx), s], 1) for dx in (-offset, offset)]
    xy = np.concatenate(lanes)
    near_x_road = np.abs(xy[:, 1]) < ROAD_HALF_WIDTH + 0.5
    near_cross = np.abs(xy[:, 0] - CROSS_X) < ROAD_HALF_WIDTH + 0.5
    xy = xy[~(near_x_road & near_cross)]  # the junction square, where the two road layers overlap
    if shift > 0:  # a shifted point must not land on the other road
        xy = xy[(np.abs(xy[:, 1]) > ROAD_HALF_WIDTH + 0.5) & (np.abs(xy[:, 0] - CROSS_X) > ROAD_HALF_WIDTH + 0.5)]
    on_road = (np.abs(xy[:, 1]) < ROAD_HALF_WIDTH) | (np.abs(xy[:, 0] - CROSS_X) < ROAD_HALF_WIDTH)
    on_cross = np.abs(xy[:, 0] - CROSS_X) < ROAD_HALF_WIDTH
    lift = np.where(on_cross, 2 * ROAD_LIFT, np.where(on_road, ROAD_LIFT, 0.0))
    return np.concatenate([xy, (surface_height(xy[:, 0], xy[:, 1], hilly) + lift)[:, None]], axis=1)


def visible_from(static: StaticMesh, eye: NDArray[np.float64], points: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Independent occlusion test (trimesh ray cast, world frame): nothing within the sight line up to 0.2 m
    before each point."""
    mesh = trimesh.Trimesh(static.vertices, static.faces, process=False)
    directions = points - eye
    distance = np.linalg.norm(directions, axis=1)
    locations, ray_index, _ = mesh.ray.intersects_location(
        np.repeat(eye[None], len(points), 0), directions / distance[:, None], multiple_hits=False
    )
    first_hit = np.full(len(points), np.inf)
    first_hit[ray_index] = np.linalg.norm(locations - eye, axis=1)
    return first_hit > distance - 0.2


def road_near_pixel(image: NDArray[np.uint8], uv: NDArray[np.float64], radius: int = 1) -> NDArray[np.bool_]:
    """For each ``uv [M, 2]``: is a road pixel within ``radius`` px of the nearest pixel (the rasteriser snaps
    vertices to whole pixels, so silhouettes are exact to about one pixel)."""
    height, width = image.shape[:2]
    road = is_road_pixel(image)
    u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    found = np.zeros(len(uv), dtype=bool)
    for dv in range(-radius, radius + 1):
        for du in range(-radius, radius + 1):
            found |= road[np.clip(v + dv, 0, height - 1), np.clip(u + du, 0, width - 1)]
    return found


def ego_pose(x: float, y: float, yaw: float, hilly: bool) -> NDArray[np.float64]:
    """Ego-to-world on the ground below the footprint centre, yaw only."""
    return pose_matrix(x, y, float(surface_height(np.array(x), np.array(y), hilly)), yaw)


def snapshot(
    ego_to_world: NDArray[np.float64],
    actors: list[ActorBox] | None = None,
    lights: list[LightHead] | None = None,
    time_s: float = 0.0,
) -> SceneSnapshot:
    ego_box = ActorBox(
        Agent.VEHICLE, ego_to_world[:3, 3] + [0.0, 0.0, 0.8], 0.0, np.array([4.5, 1.9, 1.6]), (255, 255, 255)
    )
    return SceneSnapshot(time_s, ego_to_world, actors or [], lights or [], ego_box)


def to_ego(ego_to_world: NDArray[np.float64], points_world: NDArray[np.float64]) -> NDArray[np.float64]:
    return (points_world - ego_to_world[:3, 3]) @ ego_to_world[:3, :3]


def project(camera, points_ego: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """OpenCV pixel coordinates ``[M, 2]`` and depth ``[M]`` of ego points in ``camera`` (a ``CameraSpec``)."""
    ego_to_cam = np.linalg.inv(camera.extrinsics)
    cam = points_ego @ ego_to_cam[:3, :3].T + ego_to_cam[:3, 3]
    uvw = cam @ camera.intrinsics.T
    depth = cam[:, 2]
    return uvw[:, :2] / np.where(np.abs(depth) < 1e-9, 1e-9, depth)[:, None], depth


def is_road_pixel(rgb: NDArray[np.uint8]) -> NDArray[np.bool_]:
    """Magenta test on ``[..., 3]`` colours: red and blue well above green."""
    rgb = rgb.astype(np.int32)
    return (rgb[..., 0] > 2 * rgb[..., 1] + 40) & (rgb[..., 2] > 2 * rgb[..., 1] + 40)
