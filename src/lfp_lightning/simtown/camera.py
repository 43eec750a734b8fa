"""Pinhole cameras of SimTown, rendered by Panda3D's software rasteriser.

``CameraRenderer`` draws the four rig cameras (docs/simtown_sensors.md) with
Panda3D's ``p3tinydisplay`` offscreen pipe: a real scan-line rasteriser with
a depth buffer, needing neither a GPU nor a display. The static town is
uploaded once, cut into square tiles so that view-frustum culling drops what
a camera cannot see; vehicles, pedestrians and traffic-light heads (solids
from ``actor_shapes``, shared with the LiDAR) form two small meshes rebuilt
per frame, one lit and one of glowing lamps. See ``docs/simtown_sensors.md``.

Geometry conventions (``lfp_lightning.data.rig``): world x east, y north,
z up (metres); ego x forward, y left, z up; cameras in OpenCV axes (x right,
y down, z forward) with camera-to-ego extrinsics ``T`` and pinhole ``K``.
The Panda3D lens is set from ``K`` so that a point ``p_cam`` is drawn at the
pixel whose centre is ``K p_cam / z`` with OpenCV's convention (pixel ``(u, v)``
has its centre at integer ``(u, v)``); ``tests/simtown/test_simtown_sensors_camera.py``
checks this against rendered markers.

Weather (``Weather``): ambient + directional sun light, a sky dome with a
zenith-to-horizon gradient, Panda3D exponential fog, darker wet road, and,
as seeded numpy post-processing, rain streaks and sensor noise.

Helpers live in ``camera_lens`` (the lens from ``K``, decal depth offsets),
``panda_meshes`` (triangle meshes, sky dome, per-frame actor layers) and
``image_noise`` (rain and sensor noise).
"""

from __future__ import annotations

import math
import zlib

import numpy as np
from numpy.typing import NDArray
from panda3d.core import (
    AmbientLight,
    Camera,
    DirectionalLight,
    Fog,
    FrameBufferProperties,
    GeomNode,
    GraphicsEngine,
    GraphicsOutput,
    GraphicsPipe,
    GraphicsPipeSelection,
    LVector3f,
    Material,
    NodePath,
    Texture,
    WindowProperties,
    loadPrcFileData,
)

from lfp_lightning.core.label_classes import Agent, Signal
from lfp_lightning.data.rig import CameraSpec, SensorRig
from lfp_lightning.simtown.actor_shapes import LIGHT_LAMPS, SOLID_PARTS, VEHICLE_LAMPS, light_head_boxes, part_boxes
from lfp_lightning.simtown.camera_lens import CV_FROM_PANDA, decal_depth_offset, panda_lens_for, panda_mat
from lfp_lightning.simtown.image_noise import ImageNoise
from lfp_lightning.simtown.panda_meshes import DynamicLayer, records_geom, sky_dome, triangle_records
from lfp_lightning.simtown.scene import SceneSnapshot, StaticMesh, SurfaceClass, planar_within
from lfp_lightning.simtown.weather import Weather

__all__ = ["CameraRenderer", "decal_depth_offset", "panda_lens_for"]

# Software rasteriser only: no X11, GLX or EGL module is ever loaded.
loadPrcFileData(
    "lfp_lightning.simtown.camera",
    "load-display p3tinydisplay\naux-display p3tinydisplay\naudio-library-name null\n"
    "sync-video 0\nframebuffer-multisample 0\nnotify-level-display error\n",
)

_WET_CLASSES = (SurfaceClass.ROAD, SurfaceClass.MARKING, SurfaceClass.SIDEWALK)

# Decals: roads lie a few cm above the terrain and markings a few cm above roads (world_mesh). The software
# rasteriser snaps vertices to whole pixels, which tilts each triangle's depth plane; on ground seen at a
# grazing angle half a pixel is worth 0.5 * d^2 / (fy * h) metres of depth at range d (h: camera height),
# i.e. a constant 0.5 * near / (fy * h) in window depth. A depth offset of one pixel's worth per decal layer
# (Panda3D DepthOffsetAttrib; tinydisplay counts 1/65536 of the depth range) keeps each layer above the one
# below; what it costs is about one pixel of overdraw where a decal meets a solid (a tyre on the road).
_DECAL_LAYER: dict[int, int] = {SurfaceClass.ROAD: 1, SurfaceClass.SIDEWALK: 1, SurfaceClass.MARKING: 2}
_TILES_PER_BLOCK = 4  # static tiles grouped for culling: a block of 4 x 4 tiles (160 m at 40 m tiles)
_ACTOR_DRAW_ORDER = 1 << 24  # the dynamic layers draw after every static tile
_LAMP_ON = {Signal.RED: (255, 30, 20), Signal.YELLOW: (255, 200, 0), Signal.GREEN: (40, 255, 90)}
_LAMP_OFF = {Signal.RED: (70, 15, 15), Signal.YELLOW: (70, 55, 10), Signal.GREEN: (15, 60, 25)}
_VEHICLE_LAMPS_ON = np.array([(255, 248, 215), (255, 248, 215), (255, 25, 20), (255, 25, 20)], np.float64)
_VEHICLE_LAMPS_OFF = np.array([(170, 170, 160), (170, 170, 160), (120, 14, 12), (120, 14, 12)], np.float64)
_SKIN = np.array([217.0, 173.0, 140.0])
_HOUSING = np.array([30.0, 30.0, 30.0])


class CameraRenderer:
    """Render the rig cameras of one town: ``render(snapshot, weather) -> {name: [H,W,3] uint8}``.

    ``static`` is uploaded once (tiles of ``tile_m`` metres for culling);
    ``near_m``/``far_m`` clip the view. Actors, pedestrians and light heads
    form two small meshes rebuilt per frame (lit solids, glowing lamps).
    Call ``close()`` (or use ``with``) to free the offscreen buffers.
    """

    def __init__(
        self,
        static: StaticMesh,
        rig: SensorRig,
        *,
        tile_m: float = 40.0,
        near_m: float = 0.5,
        far_m: float = 120.0,
    ) -> None:
        self._rig = rig
        self._far = far_m
        self._decal_offset = decal_depth_offset(rig, near_m)
        self._root = NodePath("simtown")
        self._wet_nodes: list[NodePath] = []
        terrain = np.asarray(static.face_class) == SurfaceClass.TERRAIN
        self._terrain_albedo = (
            np.asarray(static.face_colors)[terrain].mean(axis=0) / 255.0
            if terrain.any()
            else np.array([0.35, 0.45, 0.3])
        )
        self._build_static(static, tile_m)
        self._solids = DynamicLayer(self._root, "actors", lit=True, draw_order=_ACTOR_DRAW_ORDER)
        self._lamps = DynamicLayer(self._root, "lamps", lit=False, draw_order=2 * _ACTOR_DRAW_ORDER)
        self._sky: NodePath | None = None
        self._ambient = self._root.attach_new_node(AmbientLight("ambient"))
        self._sun = self._root.attach_new_node(DirectionalLight("sun"))
        self._root.set_light(self._ambient)
        self._root.set_light(self._sun)
        # A white material makes the lit colour light x albedo: without one, tinydisplay takes the vertex
        # colour as the material and then modulates by it again (albedo squared).
        albedo = Material("albedo")
        albedo.set_ambient((1.0, 1.0, 1.0, 1.0))
        albedo.set_diffuse((1.0, 1.0, 1.0, 1.0))
        self._root.set_material(albedo)
        self._fog = Fog("fog")
        self._weather: Weather | None = None

        selection = GraphicsPipeSelection.get_global_ptr()
        self._pipe = selection.make_pipe("TinyOffscreenGraphicsPipe", "p3tinydisplay")
        if self._pipe is None:
            raise RuntimeError("CameraRenderer: Panda3D's p3tinydisplay offscreen pipe is not available")
        self._engine = GraphicsEngine(self._pipe)
        self._outputs: dict[str, tuple[GraphicsOutput, Texture, NodePath, CameraSpec]] = {}
        self._noise = {(c.height, c.width): ImageNoise(c.height, c.width) for c in rig.all_cameras}
        for spec in rig.all_cameras:
            self._outputs[spec.name] = self._make_camera(spec, near_m, far_m)

    # ------------------------------------------------------------------ setup
    def _build_static(self, static: StaticMesh, tile_m: float) -> None:
        """One GeomNode per (tile, surface class): culled per tile, decal classes lifted by a depth offset.

        The tiles hang under one group node per block of ``_TILES_PER_BLOCK``² tiles, so that a camera's cull
        tests a block once and its tiles only when the block is partly in view (a tile's bounds lie inside its
        block's). The groups carry no render state and the draw order is each tile's fixed bin index, so the
        picture is the same as with every tile tested.
        """
        static_np = self._root.attach_new_node("static")
        corners = np.asarray(static.vertices, dtype=np.float32)[static.faces]  # [F,3,3]
        centroid = (corners[:, 0] + corners[:, 1] + corners[:, 2]) / np.float32(3)  # corners.mean(axis=1), 5x faster
        tile = np.floor(centroid[:, :2] / tile_m).astype(np.int64)
        blocks: dict[tuple[int, int], NodePath] = {}
        face_class = np.asarray(static.face_class, dtype=np.int64)
        key = (tile[:, 0] * 1_000_003 + tile[:, 1]) * 256 + face_class
        order = np.argsort(key, kind="stable")
        uniq, starts = np.unique(key[order], return_index=True)
        bounds = [*starts.tolist(), len(order)]
        records = triangle_records(corners[order], np.asarray(static.face_colors)[order], normals_up=True)
        for index in range(len(uniq)):
            first, end = bounds[index], bounds[index + 1]  # faces order[first:end], vertex rows 3 * first...
            surface = int(face_class[order[first]])
            geom_node = GeomNode(f"tile{index}")
            geom_node.add_geom(records_geom(records[3 * first : 3 * end]))
            block_key = (int(tile[order[first], 0]) // _TILES_PER_BLOCK, int(tile[order[first], 1]) // _TILES_PER_BLOCK)
            block = blocks.get(block_key)
            if block is None:
                block = blocks[block_key] = static_np.attach_new_node(f"block{block_key[0]}_{block_key[1]}")
            node = block.attach_new_node(geom_node)
            node.set_bin("fixed", index)  # a fixed draw order: ties in the depth test resolve the same every run
            if surface in _DECAL_LAYER:
                node.set_depth_offset(_DECAL_LAYER[surface] * self._decal_offset)
            if surface in _WET_CLASSES:
                self._wet_nodes.append(node)
        static_np.set_two_sided(True)  # the town's winding is not guaranteed

    def _make_camera(
        self, spec: CameraSpec, near_m: float, far_m: float
    ) -> tuple[GraphicsOutput, Texture, NodePath, CameraSpec]:
        fb = FrameBufferProperties()
        fb.set_rgb_color(True)
        fb.set_color_bits(24)
        fb.set_depth_bits(24)
        win = WindowProperties.size(spec.width, spec.height)
        buffer = self._engine.make_output(
            self._pipe, f"cam_{spec.name}", 0, fb, win, GraphicsPipe.BF_refuse_window, None, None
        )
        if buffer is None:
            raise RuntimeError(f"CameraRenderer: could not create a {spec.width}x{spec.height} offscreen buffer")
        texture = Texture(f"rgb_{spec.name}")
        buffer.add_render_texture(texture, GraphicsOutput.RTM_copy_ram)
        buffer.set_clear_color_active(True)
        buffer.set_clear_depth_active(True)
        camera = Camera(f"camera_{spec.name}", panda_lens_for(spec, near_m, far_m))
        camera_np = self._root.attach_new_node(camera)
        region = buffer.make_display_region()
        region.set_camera(camera_np)
        return buffer, texture, camera_np, spec

    def _apply_weather(self, weather: Weather) -> None:
        if weather == self._weather:
            return
        self._weather = weather
        self._ambient.node().set_color((*weather.ambient(), 1.0))  # type: ignore[attr-defined]
        sun = weather.sun_intensity()
        self._sun.node().set_color((*sun, 1.0))  # type: ignore[attr-defined]
        toward_sun = weather.sun_direction()
        self._sun.node().set_direction(LVector3f(*(-toward_sun).tolist()))  # type: ignore[attr-defined]
        fog_mix = min(1.0, weather.fog_density * 80.0)
        horizon = tuple(
            (1 - fog_mix) * h + fog_mix * f for h, f in zip(weather.sky_horizon, weather.fog_color, strict=True)
        )
        zenith = tuple(
            (1 - fog_mix * 0.6) * z + fog_mix * 0.6 * f
            for z, f in zip(weather.sky_zenith, weather.fog_color, strict=True)
        )
        if self._sky is not None:
            self._sky.remove_node()
        sun_height = max(0.0, math.sin(math.radians(weather.sun_altitude_deg)))
        light = np.array(weather.ambient()) + np.array(weather.sun_intensity()) * sun_height
        ground = np.clip(self._terrain_albedo * light, 0.0, 1.0) * (1 - fog_mix) + np.array(horizon) * fog_mix
        self._sky = self._root.attach_new_node(sky_dome(self._far * 0.9, zenith, horizon, ground))
        self._sky.set_bin("background", 0)
        self._sky.set_depth_write(False)
        self._sky.set_depth_test(False)
        self._sky.set_light_off(2)
        self._sky.set_fog_off(2)
        self._sky.set_two_sided(True)
        if weather.fog_density > 0:
            self._fog.set_color(*horizon)
            self._fog.set_exp_density(weather.fog_density)
            self._root.set_fog(self._fog)
        else:
            self._root.clear_fog()
        darken = 1.0 - 0.35 * weather.wetness
        for node in self._wet_nodes:
            node.set_color_scale(darken, darken, darken, 1.0)
        for output in self._outputs.values():
            output[0].set_clear_color((*horizon, 1.0))

    # ------------------------------------------------------------------ frame
    def _place_actors(self, snapshot: SceneSnapshot, weather: Weather) -> None:
        """Rebuild the two dynamic layers (lit solids, glowing lamps) from the actors and lights in view range."""
        unknown = sorted({int(a.kind) for a in snapshot.actors} - set(SOLID_PARTS))
        if unknown:
            raise ValueError(f"SceneSnapshot.actors: kind must be Agent.VEHICLE or PEDESTRIAN, got {unknown}")
        ego = np.asarray(snapshot.ego_to_world, dtype=np.float64)[:2, 3]
        reach = self._far + 10.0
        actor_near = planar_within([a.center for a in snapshot.actors], ego, reach)
        head_near = planar_within([h.position for h in snapshot.lights], ego, reach)
        actors = [a for a, near in zip(snapshot.actors, actor_near, strict=True) if near]
        vehicles = [a for a in actors if a.kind == Agent.VEHICLE]
        walkers = [a for a in actors if a.kind == Agent.PEDESTRIAN]
        heads = [h for h, near in zip(snapshot.lights, head_near, strict=True) if near]
        solids, solid_colors = [], []
        body, _ = part_boxes(vehicles, SOLID_PARTS[Agent.VEHICLE])
        paint = np.array([a.color for a in vehicles], np.float64).reshape(-1, 3)
        glass = 40.0 + 0.25 * paint + np.array([0.0, 8.0, 18.0])
        solids.append(body)
        solid_colors.append(np.stack([paint, glass], axis=1).reshape(-1, 3))  # SOLID_PARTS order: body, cabin
        body, _ = part_boxes(walkers, SOLID_PARTS[Agent.PEDESTRIAN])
        clothes = np.array([a.color for a in walkers], np.float64).reshape(-1, 3)
        solids.append(body)
        solid_colors.append(np.stack([clothes, np.broadcast_to(_SKIN, clothes.shape)], axis=1).reshape(-1, 3))
        housings = light_head_boxes(heads)
        solids.append(housings)
        solid_colors.append(np.broadcast_to(_HOUSING, (len(housings), 3)))
        self._solids.update(np.concatenate(solids), np.concatenate(solid_colors).astype(np.uint8))

        lamp_boxes, _ = part_boxes(vehicles, VEHICLE_LAMPS)
        lamp_colors = np.tile(_VEHICLE_LAMPS_ON if weather.lamps_on else _VEHICLE_LAMPS_OFF, (len(vehicles), 1))
        signal_boxes = light_head_boxes(heads, lamps=True)
        states = np.array([int(h.state) for h in heads], np.int64)
        signal_colors = np.array(
            [[_LAMP_ON[s] if state == s else _LAMP_OFF[s] for s, _, _ in LIGHT_LAMPS] for state in states], np.float64
        ).reshape(-1, 3)
        self._lamps.update(
            np.concatenate([lamp_boxes, signal_boxes]), np.concatenate([lamp_colors, signal_colors]).astype(np.uint8)
        )

    def render(
        self, snapshot: SceneSnapshot, weather: Weather, rng: np.random.Generator | None = None
    ) -> dict[str, NDArray[np.uint8]]:
        """Images ``{camera name: [H, W, 3] uint8}`` of ``snapshot`` under ``weather``.

        ``rng`` drives rain streaks and sensor noise; without one a generator
        seeded from ``snapshot.time_s`` and the weather name is used, so the
        same call gives the same bytes.
        """
        if not self._outputs:
            raise RuntimeError("CameraRenderer.render: the renderer was closed")
        ego_to_world = np.asarray(snapshot.ego_to_world, dtype=np.float64)
        if ego_to_world.shape != (4, 4) or not np.isfinite(ego_to_world).all():
            raise ValueError(f"SceneSnapshot.ego_to_world: expected a finite 4x4 matrix, got {ego_to_world.shape}")
        if rng is None:
            seed = (round(snapshot.time_s * 1000.0), zlib.crc32(weather.name.encode()))
            rng = np.random.default_rng(seed)
        self._apply_weather(weather)
        self._place_actors(snapshot, weather)
        assert self._sky is not None
        self._sky.set_pos(*ego_to_world[:3, 3].tolist())
        for _, _, camera_np, spec in self._outputs.values():
            camera_np.set_mat(panda_mat(ego_to_world @ spec.extrinsics @ CV_FROM_PANDA))
        self._engine.render_frame()
        images = {}
        for name, (_, texture, _, spec) in self._outputs.items():
            raw = np.frombuffer(texture.get_ram_image_as("RGB"), dtype=np.uint8)
            rows = raw.reshape(texture.get_y_size(), texture.get_x_size(), 3)  # bottom row first
            image = np.ascontiguousarray(rows[: spec.height, : spec.width][::-1])
            images[name] = self._noise[(spec.height, spec.width)].apply(image, weather, rng)
        return images

    def close(self) -> None:
        """Release the offscreen buffers (the renderer cannot be used afterwards)."""
        if self._outputs:
            self._engine.remove_all_windows()
            self._outputs.clear()
        self._root.remove_node()

    def __enter__(self) -> CameraRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
