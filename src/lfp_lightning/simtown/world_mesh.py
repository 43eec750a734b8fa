"""The static world of a town as one coloured triangle mesh (``scene.StaticMesh``).

Built once per town, deterministically from the town and a seed:

* terrain: a grid of 8 m cells, 5 cm below the road surface;
* road surfaces: a quad strip per vehicle lane (normal and junction-internal)
  plus each junction's polygon, lifted onto the terrain;
* markings 2 cm above the road: dashed lines (3 m on, 6 m off) between lanes
  of one direction, a solid yellow centre line, solid white edge lines, stop
  lines at controlled junction entries, zebra crossings;
* sidewalks and walking areas, 12 cm above the road;
* buildings (boxes) in the blocks between roads, and low-poly trees;
* traffic-light poles at the far-right corner of each signalised junction,
  with an arm over the lanes that leave it: every head hangs across the
  junction from the stop line it governs (the US far-side layout), so a driver
  waiting at the line sees it ahead; the heads themselves are dynamic
  (``scene.LightHead``, placed by ``traffic_light_mounts``).

Everything is in the world frame (SUMO x, y; z up; metres).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.polyline import cumulative_length
from lfp_lightning.simtown.scene import StaticMesh, SurfaceClass
from lfp_lightning.simtown.towns import LaneShape, Town

if TYPE_CHECKING:  # SciPy's import costs half a second: only a mesh build needs it (mesh_store caches meshes)
    from scipy.spatial import cKDTree

__all__ = ["LightMount", "MeshBuilder", "build_static_mesh", "far_side_distance", "traffic_light_mounts"]

TERRAIN_DROP_M = 0.05
MARKING_LIFT_M = 0.02
SIDEWALK_LIFT_M = 0.12
MARKING_WIDTH_M = 0.15
LIGHT_HEIGHT_M = 5.0  # head centre above the road under it
FAR_SIDE_BEYOND_M = 1.0  # a head hangs this far past the junction's far edge, along its approach
FAR_SIDE_MIN_M = 8.0  # and at least this far past its stop line (tiny or degenerate junction shapes)
POLE_CLEARANCE_M = 0.6  # a pole stands at least this far outside every vehicle lane
MESH_STEP_M = 4.0

ASPHALT = (70, 70, 74)
WHITE = (225, 225, 220)
YELLOW = (225, 185, 40)
SIDEWALK = (165, 160, 150)
GRASS = (88, 128, 62)
POLE = (60, 60, 60)
TRUNK = (100, 70, 45)
BUILDING_COLORS = ((176, 160, 140), (150, 150, 160), (190, 180, 165), (130, 110, 100), (200, 195, 185), (120, 130, 140))
CROWN_COLORS = ((50, 110, 45), (65, 125, 50), (40, 95, 40))


class MeshBuilder:
    """Accumulates triangles with a colour and a class each; ``build()`` gives the ``StaticMesh``."""

    def __init__(self) -> None:
        self._vertices: list[NDArray[np.float64]] = []
        self._faces: list[NDArray[np.int64]] = []
        self._colors: list[NDArray[np.uint8]] = []
        self._classes: list[NDArray[np.uint8]] = []
        self._count = 0

    def add(
        self,
        vertices: NDArray[np.float64],
        faces: NDArray[np.int64],
        color: tuple[int, int, int] | NDArray[np.uint8],
        surface: SurfaceClass,
    ) -> None:
        """Add a triangle set: ``vertices [V, 3]``, ``faces [F, 3]`` (local indices), one colour or ``[F, 3]``."""
        if faces.size == 0:
            return
        self._vertices.append(np.asarray(vertices, dtype=np.float64))
        self._faces.append(np.asarray(faces, dtype=np.int64) + self._count)
        colors = np.asarray(color, dtype=np.uint8)
        self._colors.append(np.broadcast_to(colors, (faces.shape[0], 3)).copy())
        self._classes.append(np.full(faces.shape[0], int(surface), dtype=np.uint8))
        self._count += vertices.shape[0]

    def add_strip(
        self, left: NDArray[np.float64], right: NDArray[np.float64], color: tuple[int, int, int], surface: SurfaceClass
    ) -> None:
        """Quad strip between two polylines ``[M, 3]`` (upward-facing when ``left`` is left of travel)."""
        self.add_strips(left[None], right[None], color, surface)

    def add_strips(
        self, left: NDArray[np.float64], right: NDArray[np.float64], color: tuple[int, int, int], surface: SurfaceClass
    ) -> None:
        """Quad strips between ``left[j]`` and ``right[j]`` (``[K, M, 3]``) as one part, strip after strip."""
        k, m = left.shape[:2]
        if k == 0 or m < 2:
            return
        vertices = np.concatenate([left, right], axis=1).reshape(-1, 3)  # strip j: its left then its right
        i = np.arange(m - 1)
        faces = np.concatenate([np.stack([i, i + m, i + 1], 1), np.stack([i + 1, i + m, i + m + 1], 1)])
        self.add(vertices, (faces[None] + 2 * m * np.arange(k)[:, None, None]).reshape(-1, 3), color, surface)

    def add_box(
        self,
        center_xy: tuple[float, float],
        size_xy: tuple[float, float],
        yaw: float,
        z0: float,
        z1: float,
        color: tuple[int, int, int],
        surface: SurfaceClass,
    ) -> None:
        """An upright box from ``z0`` to ``z1`` (five faces, no bottom)."""
        c, s = math.cos(yaw), math.sin(yaw)
        hx, hy = size_xy[0] / 2, size_xy[1] / 2
        corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]]) @ np.array([[c, s], [-s, c]]) + center_xy
        bottom = np.column_stack([corners, np.full(4, z0)])
        top = np.column_stack([corners, np.full(4, z1)])
        vertices = np.concatenate([bottom, top])
        faces = [[4, 5, 6], [4, 6, 7]]
        for k in range(4):
            n = (k + 1) % 4
            faces += [[k, n, n + 4], [k, n + 4, k + 4]]
        self.add(vertices, np.array(faces), color, surface)

    def add_fan(self, ring: NDArray[np.float64], color: tuple[int, int, int], surface: SurfaceClass) -> None:
        """A polygon ``[M, 3]`` triangulated as a fan around its centroid (fine for near-convex shapes)."""
        m = ring.shape[0]
        if m < 3:
            return
        centre = ring.mean(axis=0, keepdims=True)
        vertices = np.concatenate([centre, ring])
        i = np.arange(m)
        faces = np.stack([np.zeros(m, dtype=np.int64), 1 + i, 1 + (i + 1) % m], axis=1)
        self.add(vertices, faces, color, surface)

    def build(self) -> StaticMesh:
        if not self._faces:
            raise ValueError("MeshBuilder.build: no triangles were added")
        return StaticMesh(
            vertices=np.concatenate(self._vertices).astype(np.float32),
            faces=np.concatenate(self._faces).astype(np.int32),
            face_colors=np.concatenate(self._colors),
            face_class=np.concatenate(self._classes),
        )


def _normals(line: NDArray[np.float64]) -> NDArray[np.float64]:
    """Horizontal left normals ``[M, 3]`` of a polyline ``[M, 3]`` (central differences)."""
    tangent = np.gradient(line[:, :2], axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    return np.column_stack([-tangent[:, 1], tangent[:, 0], np.zeros(len(line))])


def _coarse(lane: LaneShape, step: float = MESH_STEP_M) -> NDArray[np.float64]:
    """Lane centre resampled at <= ``step`` metres (keeps both ends)."""
    n = max(2, math.ceil(lane.arc[-1] / step) + 1)
    s = np.linspace(0.0, lane.arc[-1], n)
    return np.stack([np.interp(s, lane.arc, lane.centre[:, k]) for k in range(3)], axis=1)


def _ribbon(town: Town, line: NDArray[np.float64], lateral: float, width: float, lift: float) -> tuple:
    """Left and right ``[M, 3]`` borders of a strip ``width`` wide centred ``lateral`` metres left of ``line``."""
    left, right = _ribbons(town, line[None], lateral, width, lift)
    return left[0], right[0]


def _ribbons(
    town: Town, lines: NDArray[np.float64], lateral: float, width: float, lift: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Strip borders of ``K`` polylines of equal length at once: ``lines [K, M, 3]`` -> left, right ``[K, M, 3]``.

    Each border is the line offset sideways along its horizontal left normal (central differences along each
    line) and re-lifted onto the terrain (``+ lift``); elementwise, so batching changes no bit of a vertex.
    """
    tangent = np.gradient(lines[..., :2], axis=1)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-9)
    normals = np.stack([-tangent[..., 1], tangent[..., 0], np.zeros(tangent.shape[:-1])], axis=-1)
    sides = [lines + (lateral + width / 2) * normals, lines + (lateral - width / 2) * normals]
    ground = town.lift(lines[..., 0], lines[..., 1])
    for side in sides:
        side[..., 2] = lines[..., 2] + (town.lift(side[..., 0], side[..., 1]) - ground) + lift
    return sides[0], sides[1]


def _add_terrain(builder: MeshBuilder, town: Town, margin: float = 80.0, cell: float = 8.0) -> None:
    x0, y0, x1, y1 = town.bounds()
    xs = np.arange(x0 - margin, x1 + margin + cell, cell)
    ys = np.arange(y0 - margin, y1 + margin + cell, cell)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    gz = town.terrain.height(gx, gy) - TERRAIN_DROP_M
    vertices = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    nx = len(xs)
    r, c = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
    a = (r * nx + c).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + nx + 1], 1), np.stack([a, a + nx + 1, a + nx], 1)])
    shade = (np.sin(vertices[faces[:, 0], 0] * 0.05) * np.cos(vertices[faces[:, 0], 1] * 0.07) * 12).astype(np.int16)
    colors = np.clip(np.asarray(GRASS, dtype=np.int16)[None, :] + shade[:, None], 0, 255).astype(np.uint8)
    builder.add(vertices, faces, colors, SurfaceClass.TERRAIN)


def _add_roads(builder: MeshBuilder, town: Town) -> None:
    for lane in town.lanes.values():
        line = _coarse(lane)
        if lane.kind == "vehicle":
            left, right = _ribbon(town, line, 0.0, lane.width, 0.0)
            builder.add_strip(left, right, ASPHALT, SurfaceClass.ROAD)
        elif lane.kind == "sidewalk":
            left, right = _ribbon(town, line, 0.0, lane.width, SIDEWALK_LIFT_M)
            builder.add_strip(left, right, SIDEWALK, SurfaceClass.SIDEWALK)
        elif lane.kind == "crossing":
            _add_zebra(builder, town, lane)
    for node in town.net.getNodes():
        shape = np.asarray(node.getShape(), dtype=np.float64)
        if shape.shape[0] < 3:
            continue
        ring = np.column_stack([shape[:, :2], town.lift(shape[:, 0], shape[:, 1]) - 0.01])
        builder.add_fan(ring, ASPHALT, SurfaceClass.ROAD)
    for lane in town.lanes.values():
        if lane.kind == "walkingarea" and lane.centre.shape[0] >= 3:
            ring = lane.centre.copy()
            ring[:, 2] += SIDEWALK_LIFT_M
            builder.add_fan(ring, SIDEWALK, SurfaceClass.SIDEWALK)


def _add_zebra(builder: MeshBuilder, town: Town, lane: LaneShape) -> None:
    """Zebra stripes: 0.5 m bars every 1 m along the crossing, the crossing's full width."""
    starts = np.arange(0.5, lane.arc[-1] - 0.5, 1.0)
    if not len(starts):
        return
    s = np.stack([starts, starts + 0.5], axis=1)  # [K, 2] arc of each bar's ends
    bars = np.stack([np.interp(s, lane.arc, lane.centre[:, k]) for k in range(3)], axis=-1)  # [K, 2, 3]
    builder.add_strips(*_ribbons(town, bars, 0.0, lane.width, MARKING_LIFT_M), WHITE, SurfaceClass.MARKING)


def _dash_pieces(line: NDArray[np.float64], on: float = 3.0, off: float = 6.0) -> list[NDArray[np.float64]]:
    arc = cumulative_length(line)
    pieces = []
    for s0 in np.arange(1.0, arc[-1] - 0.5, on + off):
        s = np.linspace(s0, min(s0 + on, arc[-1]), 3)
        pieces.append(np.stack([np.interp(s, arc, line[:, k]) for k in range(3)], axis=1))
    return pieces


def _has_opposite(edge: object) -> bool:
    from_node, to_node = edge.getFromNode(), edge.getToNode()  # type: ignore[attr-defined]
    return any(e.getToNode() is from_node for e in to_node.getOutgoing())


def _add_markings(builder: MeshBuilder, town: Town) -> None:
    for edge in town.net.getEdges(withInternal=False):
        lanes = [town.lanes[lane.getID()] for lane in edge.getLanes() if lane.getID() in town.lanes]
        lanes = sorted((lane for lane in lanes if lane.kind == "vehicle"), key=lambda lane: lane.index)
        if not lanes:
            continue
        for k, lane in enumerate(lanes):
            line = _coarse(lane, 2.0)
            half = lane.width / 2
            if k == 0:  # right edge line
                left, right = _ribbon(town, line, -half + 0.25, MARKING_WIDTH_M, MARKING_LIFT_M)
                builder.add_strip(left, right, WHITE, SurfaceClass.MARKING)
            if k == len(lanes) - 1:  # centre line (yellow) or left edge line
                color = YELLOW if _has_opposite(edge) else WHITE
                left, right = _ribbon(town, line, half - 0.12, MARKING_WIDTH_M, MARKING_LIFT_M)
                builder.add_strip(left, right, color, SurfaceClass.MARKING)
            else:  # dashed lane divider
                pieces = _dash_pieces(line)
                if pieces:
                    strips = _ribbons(town, np.stack(pieces), half, MARKING_WIDTH_M, MARKING_LIFT_M)
                    builder.add_strips(*strips, WHITE, SurfaceClass.MARKING)
            if edge.getToNode().getType() in ("traffic_light", "priority_stop", "allway_stop") or (
                edge.getToNode().getType() == "priority" and _is_minor(edge)
            ):
                end = lane.centre[-2:].copy()
                direction = (end[1] - end[0]) / max(np.linalg.norm(end[1, :2] - end[0, :2]), 1e-9)
                bar = np.stack([lane.centre[-1] - 0.5 * direction, lane.centre[-1]])
                left, right = _ribbon(town, bar, 0.0, lane.width - 0.2, MARKING_LIFT_M)
                builder.add_strip(left, right, WHITE, SurfaceClass.MARKING)


def _is_minor(edge: object) -> bool:
    """An edge that yields at its priority junction (lower priority than the best incoming one)."""
    incoming = edge.getToNode().getIncoming()  # type: ignore[attr-defined]
    return bool(edge.getPriority() < max(e.getPriority() for e in incoming))  # type: ignore[attr-defined]


def _lane_tree(town: Town) -> tuple[cKDTree, NDArray[np.float64]]:
    from scipy.spatial import cKDTree

    points = [lane.centre[:, :2] for lane in town.lanes.values()]
    widths = [np.full(len(lane.centre), lane.width / 2) for lane in town.lanes.values()]
    return cKDTree(np.concatenate(points)), np.concatenate(widths)


def _add_buildings(builder: MeshBuilder, town: Town, rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """Boxes on a jittered 24 m lattice wherever they clear every lane by 3 m; returns (x, y, radius)."""
    tree, half_widths = _lane_tree(town)
    x0, y0, x1, y1 = town.bounds()
    placed: list[tuple[float, float, float]] = []
    for gx in np.arange(x0 - 40.0, x1 + 40.0, 24.0):
        for gy in np.arange(y0 - 40.0, y1 + 40.0, 24.0):
            cx, cy = gx + rng.uniform(-4, 4), gy + rng.uniform(-4, 4)
            sx, sy = rng.uniform(9.0, 20.0), rng.uniform(9.0, 20.0)
            height = rng.uniform(6.0, 28.0)
            color = BUILDING_COLORS[int(rng.integers(len(BUILDING_COLORS)))]
            radius = math.hypot(sx, sy) / 2
            dist, idx = tree.query([cx, cy])
            if dist - half_widths[idx] < radius + 3.0 or dist > 70.0:
                continue
            corners_z = town.lift(cx + np.array([-1, 1, 1, -1]) * sx / 2, cy + np.array([-1, -1, 1, 1]) * sy / 2)
            base = float(corners_z.min()) - 0.5
            builder.add_box((cx, cy), (sx, sy), 0.0, base, base + 0.5 + height, color, SurfaceClass.BUILDING)
            placed.append((cx, cy, radius))
    return placed


def _add_tree(builder: MeshBuilder, town: Town, x: float, y: float, rng: np.random.Generator) -> None:
    z = float(town.lift(x, y)) - 0.1
    trunk_h = rng.uniform(1.8, 2.8)
    crown_r = rng.uniform(1.4, 2.4)
    crown_h = rng.uniform(2.5, 4.0)
    builder.add_box((x, y), (0.35, 0.35), 0.0, z, z + trunk_h + 0.5, TRUNK, SurfaceClass.TREE)
    sides = 6
    angles = np.arange(sides) * 2 * math.pi / sides + rng.uniform(0, math.pi)
    mid_z = z + trunk_h + crown_h * 0.4
    ring = np.column_stack([x + crown_r * np.cos(angles), y + crown_r * np.sin(angles), np.full(sides, mid_z)])
    bottom = np.array([[x, y, z + trunk_h]])
    top = np.array([[x, y, z + trunk_h + crown_h]])
    vertices = np.concatenate([ring, bottom, top])
    i = np.arange(sides)
    faces = np.concatenate(
        [
            np.stack([i, (i + 1) % sides, np.full(sides, sides + 1)], 1),
            np.stack([(i + 1) % sides, i, np.full(sides, sides)], 1),
        ]
    )
    color = CROWN_COLORS[int(rng.integers(len(CROWN_COLORS)))]
    builder.add(vertices, faces, color, SurfaceClass.TREE)


def _add_trees(
    builder: MeshBuilder, town: Town, rng: np.random.Generator, buildings: list[tuple[float, float, float]]
) -> None:
    """Trees beside sidewalks every ~14 m (outer side), kept clear of lanes and buildings."""
    from scipy.spatial import cKDTree

    tree, half_widths = _lane_tree(town)
    blocked = cKDTree(np.array([(b[0], b[1]) for b in buildings])) if buildings else None
    radii = np.array([b[2] for b in buildings]) if buildings else np.zeros(0)
    for lane in town.lanes.values():
        if lane.kind != "sidewalk" or lane.internal:
            continue
        line = lane.centre
        normals = _normals(line)
        for s in np.arange(rng.uniform(2, 10), lane.arc[-1] - 2, 14.0):
            i = int(np.searchsorted(lane.arc, s))
            i = min(i, len(line) - 1)
            p = line[i, :2] - normals[i, :2] * (lane.width / 2 + 1.6)
            dist, idx = tree.query(p)
            if dist - half_widths[idx] < 1.2:
                continue
            if blocked is not None:
                bd, bi = blocked.query(p)
                if bd < radii[bi] + 2.5:
                    continue
            _add_tree(builder, town, float(p[0]), float(p[1]), rng)


@dataclass(frozen=True)
class LightMount:
    """Where one traffic-light head hangs: across the junction from a lane's stop line, facing that lane."""

    tls_id: str
    link_index: int  # index into the TLS state string
    lane_id: str
    position: NDArray[np.float64]  # [3] world, head centre
    yaw: float  # facing direction (against the lane's travel), radians


def _ray_exit(polygon: NDArray[np.float64], origin: NDArray[np.float64], direction: NDArray[np.float64]) -> float:
    """Farthest distance (m) along the ray ``origin + t·direction`` (t > 0) that crosses ``polygon`` ``[M, 2]``'s
    outline; 0 where it crosses none."""
    if len(polygon) < 3:
        return 0.0
    a = polygon
    edge = np.roll(polygon, -1, axis=0) - a
    rel = a - origin
    denominator = edge[:, 0] * direction[1] - edge[:, 1] * direction[0]  # cross(edge, direction)
    ok = np.abs(denominator) > 1e-12
    safe = np.where(ok, denominator, 1.0)
    t = (edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0]) / safe  # distance along the ray
    u = (direction[0] * rel[:, 1] - direction[1] * rel[:, 0]) / safe  # fraction along the edge
    hit = ok & (t > 0.0) & (u >= 0.0) & (u <= 1.0)
    return float(t[hit].max()) if hit.any() else 0.0


def far_side_distance(town: Town, lane_id: str) -> float:
    """Distance (m) from ``lane_id``'s stop line (its end) to where its head hangs, along the lane's last heading:
    ``FAR_SIDE_BEYOND_M`` past the far edge of the junction polygon, at least ``FAR_SIDE_MIN_M``."""
    shape = town.lanes[lane_id]
    end, before = shape.centre[-1, :2], shape.centre[-2, :2]
    direction = (end - before) / max(float(np.linalg.norm(end - before)), 1e-9)
    node = town.net.getLane(lane_id).getEdge().getToNode()
    polygon = np.asarray([point[:2] for point in node.getShape()], dtype=np.float64).reshape(-1, 2)
    return max(_ray_exit(polygon, end, direction) + FAR_SIDE_BEYOND_M, FAR_SIDE_MIN_M)


def traffic_light_mounts(town: Town) -> list[LightMount]:
    """One head per TLS-controlled incoming vehicle lane (state of its straight link, else its first link), hung
    ``LIGHT_HEIGHT_M`` above the road on the lane's line extended across the junction (``far_side_distance``)."""
    mounts = []
    for edge in town.net.getEdges(withInternal=False):
        for lane in edge.getLanes():
            shape = town.lanes.get(lane.getID())
            if shape is None or shape.kind != "vehicle":
                continue
            links = [c for c in lane.getOutgoing() if c.getTLSID()]
            if not links:
                continue
            link = next((c for c in links if c.getDirection() == "s"), links[0])
            end, before = shape.centre[-1], shape.centre[-2]
            heading = math.atan2(end[1] - before[1], end[0] - before[0])
            xy = end[:2] + far_side_distance(town, lane.getID()) * np.array([math.cos(heading), math.sin(heading)])
            # the road's z at the stop line, carried over the terrain's rise to the far side
            ground = end[2] + float(town.lift(xy[0], xy[1]) - town.lift(end[0], end[1]))
            position = np.array([xy[0], xy[1], ground + LIGHT_HEIGHT_M])
            mounts.append(
                LightMount(link.getTLSID(), int(link.getTLLinkIndex()), lane.getID(), position, heading + math.pi)
            )
    return mounts


def _clear_of_lanes(
    tree: cKDTree, half_widths: NDArray[np.float64], start: NDArray[np.float64], outward: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The first point from ``start`` outwards (0.25 m steps, up to 10 m) that stands ``POLE_CLEARANCE_M`` clear of
    every lane in ``tree``; ``start`` pushed the whole 10 m where none does."""
    for step in np.arange(0.0, 10.25, 0.25):
        point = start + outward * step
        near = tree.query_ball_point(point, r=float(half_widths.max()) + POLE_CLEARANCE_M)
        if all(np.linalg.norm(tree.data[i] - point) > half_widths[i] + POLE_CLEARANCE_M for i in near):
            return point
    return start + outward * 10.0


def _add_light_poles(builder: MeshBuilder, town: Town, mounts: list[LightMount]) -> None:
    """Per signalised approach, a pole right of its heads on the junction's far side, clear of every vehicle lane,
    and an arm from it over the heads (which hang from the arm)."""
    vehicle = [lane for lane in town.lanes.values() if lane.kind == "vehicle"]
    if not mounts or not vehicle:
        return
    from scipy.spatial import cKDTree

    tree = cKDTree(np.concatenate([lane.centre[:, :2] for lane in vehicle]))
    half_widths = np.concatenate([np.full(len(lane.centre), lane.width / 2) for lane in vehicle])
    by_edge: dict[str, list[LightMount]] = {}
    for mount in mounts:
        by_edge.setdefault(town.lanes[mount.lane_id].edge_id, []).append(mount)
    for group in by_edge.values():
        rightmost = min(group, key=lambda m: town.lanes[m.lane_id].index)
        heading = rightmost.yaw - math.pi  # the approach's travel direction
        right = np.array([math.sin(heading), -math.cos(heading)])
        start = rightmost.position[:2] + right * town.lanes[rightmost.lane_id].width / 2
        base = _clear_of_lanes(tree, half_widths, start, right)
        top = float(rightmost.position[2]) + 0.6
        z = top - LIGHT_HEIGHT_M - 0.6 + float(town.lift(base[0], base[1]) - town.lift(*rightmost.position[:2]))
        builder.add_box((base[0], base[1]), (0.22, 0.22), heading, z - 0.1, top, POLE, SurfaceClass.POLE)
        far = max(group, key=lambda m: float(np.dot(m.position[:2] - base, -right)))
        span = float(np.dot(far.position[:2] - base, -right)) + 0.3
        if span > 0.3:
            mid = base - right * span / 2
            builder.add_box((mid[0], mid[1]), (0.15, span), heading, top - 0.25, top - 0.1, POLE, SurfaceClass.POLE)


def build_static_mesh(town: Town, seed: int = 0) -> StaticMesh:
    """The whole static world of ``town`` (deterministic for a seed)."""
    rng = np.random.default_rng([zlib.crc32(town.name.encode()), seed])
    builder = MeshBuilder()
    _add_terrain(builder, town)
    _add_roads(builder, town)
    _add_markings(builder, town)
    buildings = _add_buildings(builder, town, rng)
    _add_trees(builder, town, rng, buildings)
    _add_light_poles(builder, town, traffic_light_mounts(town))
    return builder.build()
