"""Closed-loop videos: one MP4 per route, the front camera next to a bird's-eye view with the planned path.

``VideoWriter`` encodes RGB frames ``[H, W, 3]`` uint8 with PyAV (H.264,
``libx264``, yuv420p; odd sizes are padded by one edge row / column to even)
into a hidden temp file ``.<name>.XXXX.mp4`` in the target's folder and renames
it onto the final name in ``close()``: a reader never sees a half-written
video under the final name, and ``abort()`` leaves nothing behind.

``RecordingAgent`` wraps any closed-loop / leaderboard agent (``sensors``,
``set_global_plan``, ``run_step``; optional ``setup``, ``destroy``,
``attach_world``; see ``runner``) and writes one frame per ``run_step``
(20 Hz, so the video plays in real time): the front camera (``rgb_front``,
scaled to the BEV's height) and ``bev.render_bev`` side by side, with a text
overlay (time, speed, steer / throttle / brake, the plan's signal and target
speed). Sensors the wrapper needs (``rgb_front``, ``gps``, ``imu``, ``speed``)
are added to the inner agent's ``sensors()`` when it does not declare them,
and removed from ``input_data`` before the inner agent sees it, so its inputs
are unchanged. The plan drawn is ``getattr(inner, "last_plan", None)`` after
the inner ``run_step``.

One ``RecordingAgent`` records one route. The runner calls ``destroy`` only
after a route ends normally; when ``run_route`` raises, call ``abort()`` (or
use the agent as a context manager) so that no partial video is left::

    with RecordingAgent(agent, out / f"{route.route_id}.mp4", rig=rig, town=town) as recorder:
        runner.run_route(route, recorder)
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import av
import numpy as np
from numpy.typing import ArrayLike, NDArray
from PIL import Image, ImageDraw, ImageFont

from lfp_lightning.agents.carla_io import GeoReference, carla_sensor_specs, flip_y
from lfp_lightning.agents.lfp_agent import ego_pose_from_carla, sensor_reading, speed_from_carla
from lfp_lightning.closed_loop.recording.bev import LaneIndex, render_bev
from lfp_lightning.core.label_classes import Signal
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.planning.vehicle import CONTROL_DT_S
from lfp_lightning.simtown.towns import Town

if TYPE_CHECKING:
    from lfp_lightning.closed_loop.runner.world_view import WorldView

__all__ = ["RecordingAgent", "VideoWriter"]

CAMERA_ID = "rgb_front"
_POSE_IDS = ("gps", "imu", "speed")


_Self = TypeVar("_Self", bound="_FinalisedOnExit")


class _FinalisedOnExit:
    """Context manager: ``close()`` when the block ends normally, ``abort()`` when it raises."""

    def close(self) -> Any:
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError

    def __enter__(self: _Self) -> _Self:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class VideoWriter(_FinalisedOnExit):
    """H.264 MP4 writer of ``[H, W, 3]`` uint8 RGB frames, finalised atomically (see module docstring).

    Args:
        path: the final ``.mp4`` path (its folder is created).
        fps: frames per second.
        crf / preset: libx264 quality (lower crf = better) and speed preset.
    """

    def __init__(
        self, path: str | os.PathLike[str], fps: float = 1.0 / CONTROL_DT_S, *, crf: int = 23, preset: str = "veryfast"
    ) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"VideoWriter: path must end with .mp4, got {self.path}")
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"VideoWriter: fps must be positive, got {fps}")
        self.fps = float(fps)
        self.crf, self.preset = int(crf), str(preset)
        self.frames = 0
        self._rate = Fraction(self.fps).limit_denominator(1001)
        self._size: tuple[int, int] | None = None  # (height, width) of the frames given
        self._tmp: Path | None = None
        self._container: Any = None
        self._stream: Any = None
        self.closed = False  # the video is under ``path``
        self.aborted = False  # stopped without a video

    @property
    def temp_path(self) -> Path | None:
        """The hidden file being encoded (``None`` before the first frame and after close / abort)."""
        return self._tmp

    def _open(self, height: int, width: int) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=".mp4", dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600
        container = av.open(tmp, mode="w", format="mp4")
        self._container = container
        stream = container.add_stream("libx264", rate=self._rate, options={"crf": str(self.crf), "preset": self.preset})
        stream.width, stream.height = width + width % 2, height + height % 2
        stream.pix_fmt = "yuv420p"
        self._stream = stream
        self._size = (height, width)

    def write(self, frame: ArrayLike) -> None:
        """Append one ``[H, W, 3]`` uint8 RGB frame (every frame of a video has the first frame's size)."""
        if self.closed or self.aborted:
            raise RuntimeError(f"VideoWriter({self.path}): already {'closed' if self.closed else 'aborted'}")
        array = np.asarray(frame)
        if array.ndim != 3 or array.shape[2] != 3 or array.dtype != np.uint8 or 0 in array.shape:
            raise ValueError(
                f"VideoWriter: expected a uint8 [H, W, 3] RGB frame, got {array.dtype} {list(array.shape)}"
            )
        height, width = int(array.shape[0]), int(array.shape[1])
        if self._size is None:
            self._open(height, width)
        elif (height, width) != self._size:
            raise ValueError(
                f"VideoWriter: frame size changed mid-video from {self._size[1]}x{self._size[0]} to {width}x{height}"
            )
        if height % 2 or width % 2:
            array = np.pad(array, ((0, height % 2), (0, width % 2), (0, 0)), mode="edge")
        video_frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(array), format="rgb24")
        video_frame.pts = self.frames
        video_frame.time_base = 1 / self._rate
        self._container.mux(self._stream.encode(video_frame))
        self.frames += 1

    def close(self) -> Path:
        """Flush the encoder and move the video onto ``path`` (returned); a second call just returns it.

        Raises ``RuntimeError`` after ``abort()``, and (leaving no file) when no frame was written.
        """
        if self.closed:
            return self.path
        if self.aborted:
            raise RuntimeError(f"VideoWriter({self.path}): aborted, there is no video to close")
        if self.frames == 0:
            self.abort()
            raise RuntimeError(f"VideoWriter({self.path}): no frames were written")
        assert self._tmp is not None
        try:
            self._container.mux(self._stream.encode(None))
            self._container.close()
            self._container = None
            with open(self._tmp, "rb+") as handle:
                os.fsync(handle.fileno())
            os.replace(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self._tmp = None
        self.closed = True
        return self.path

    def abort(self) -> None:
        """Stop without a video: close the encoder and remove the temp file (the final path is not touched;
        no-op after ``close()``)."""
        if self.closed:
            return
        if self._container is not None:
            with contextlib.suppress(Exception):  # the file is deleted anyway
                self._container.close()
            self._container = None
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None
        self.aborted = True


_FONTS: dict[int, Any] = {}


def _font(size: int) -> Any:
    if size not in _FONTS:
        try:
            _FONTS[size] = ImageFont.load_default(size=size)
        except TypeError:  # Pillow < 10.1: the fixed bitmap font
            _FONTS[size] = ImageFont.load_default()
    return _FONTS[size]


class RecordingAgent(_FinalisedOnExit):
    """Wrap ``agent`` and record its route to ``path`` (see module docstring).

    The wrapper always has ``attach_world`` so that the runner hands it the ``WorldView``; it uses the
    view **for drawing only** (actors in the BEV) and forwards it only to an inner agent that has
    ``attach_world`` itself, so a non-privileged agent stays non-privileged. Without a view the BEV has
    no actors.

    Args:
        agent: the agent that drives.
        path: the ``.mp4`` to write.
        rig: the runner's sensor rig (the front camera's spec comes from it; must be the runner's rig).
        town: the town, for the lanes in the BEV (``lanes`` takes a prebuilt ``LaneIndex`` instead).
        fps: video frame rate (the runner steps at 20 Hz).
        bev_px: BEV side in pixels; the camera image is scaled to this height.
        range_m: BEV metres from the ego to each edge.
        geo: GNSS reference (ego pose for the BEV).
    """

    def __init__(
        self,
        agent: Any,
        path: str | os.PathLike[str],
        rig: SensorRig | None = None,
        town: Town | None = None,
        fps: float = 1.0 / CONTROL_DT_S,
        bev_px: int = 320,
        range_m: float = 40.0,
        *,
        lanes: LaneIndex | None = None,
        geo: GeoReference | None = None,
    ) -> None:
        if bev_px <= 0 or not range_m > 0:
            raise ValueError(f"RecordingAgent: bev_px and range_m must be positive, got {bev_px}, {range_m}")
        self.inner = agent
        self.rig = rig or SensorRig.default()
        own = {str(s["id"]): s for s in carla_sensor_specs(self.rig)}
        if CAMERA_ID not in own:
            raise ValueError(f"RecordingAgent: the rig has no front camera (have {list(self.rig.camera_names)})")
        self._own_specs = [own[k] for k in (CAMERA_ID, *_POSE_IDS)]
        self.bev_px, self.range_m = int(bev_px), float(range_m)
        self.lanes = lanes if lanes is not None else (LaneIndex(town) if town is not None else None)
        self.geo = geo or GeoReference()
        self.writer = VideoWriter(path, fps)
        self.world: WorldView | None = None
        self.route_xy: NDArray[np.float64] = np.zeros((0, 2))
        self.last_frame: NDArray[np.uint8] | None = None
        self._added: frozenset[str] = frozenset()

    @property
    def path(self) -> Path:
        """The final video path."""
        return self.writer.path

    @property
    def frames(self) -> int:
        return self.writer.frames

    # ---------------------------------------------------------------- agent protocol
    def setup(self, *args: Any, **kwargs: Any) -> None:
        if hasattr(self.inner, "setup"):
            self.inner.setup(*args, **kwargs)

    def sensors(self) -> list[dict[str, Any]]:
        """The inner agent's sensors plus ``rgb_front`` / ``gps`` / ``imu`` / ``speed`` where it lacks them."""
        specs = [dict(s) for s in self.inner.sensors()]
        declared = {str(s.get("id")) for s in specs}
        extra = [dict(s) for s in self._own_specs if s["id"] not in declared]
        self._added = frozenset(str(s["id"]) for s in extra)
        return specs + extra

    def attach_world(self, view: WorldView) -> None:
        """Keep the view for drawing; forward it only to an inner agent that takes one."""
        self.world = view
        if hasattr(self.inner, "attach_world"):
            self.inner.attach_world(view)

    def set_global_plan(
        self, global_plan_gps: Sequence[tuple[Mapping[str, float], Any]], global_plan_world_coord: Any = None
    ) -> None:
        """Forward, and keep the route (agent world ``[N, 2]``) for the BEV."""
        if global_plan_world_coord is not None and len(global_plan_world_coord):
            points = [np.asarray(p, dtype=np.float64).reshape(-1)[:2] for p, _ in global_plan_world_coord]
            self.route_xy = flip_y(np.asarray(points))
        elif global_plan_gps:
            points = [np.asarray(self.geo.to_location(float(g["lat"]), float(g["lon"]))) for g, _ in global_plan_gps]
            self.route_xy = flip_y(np.asarray(points))
        self.inner.set_global_plan(global_plan_gps, global_plan_world_coord)

    def run_step(self, input_data: Mapping[str, Any], timestamp: float) -> Any:
        """The inner agent's control; records one frame. On any error the video is aborted and the error re-raised."""
        try:
            inner_input = {k: v for k, v in input_data.items() if k not in self._added} if self._added else input_data
            control = self.inner.run_step(inner_input, timestamp)
            frame = self.compose(input_data, timestamp, control)
            self.writer.write(frame)
        except BaseException:
            self.abort()
            raise
        self.last_frame = frame
        return control

    def destroy(self) -> None:
        """Forward ``destroy``, then finalise the video (none when no step was recorded)."""
        try:
            if hasattr(self.inner, "destroy"):
                self.inner.destroy()
        finally:
            self.close()

    # ---------------------------------------------------------------- video
    def close(self) -> Path | None:
        """Finalise the video; its path, or ``None`` when no frame was recorded (nothing is written)."""
        if self.writer.aborted:
            return None
        if self.writer.frames == 0:
            self.writer.abort()
            return None
        return self.writer.close()

    def abort(self) -> None:
        """Drop the video: nothing appears under ``path`` (an already finalised video is kept)."""
        self.writer.abort()

    def compose(self, input_data: Mapping[str, Any], timestamp: float, control: Any) -> NDArray[np.uint8]:
        """One video frame ``[bev_px, W_cam + bev_px, 3]`` uint8: camera | BEV, with the text overlay."""
        bgra = np.asarray(sensor_reading(input_data, CAMERA_ID))
        if bgra.ndim != 3 or bgra.shape[2] not in (3, 4) or bgra.dtype != np.uint8:
            raise ValueError(f"RecordingAgent: {CAMERA_ID} must be uint8 [H, W, 4] BGRA, got {bgra.dtype} {bgra.shape}")
        camera = Image.fromarray(np.ascontiguousarray(bgra[..., 2::-1]))
        height = self.bev_px
        width = max(1, round(camera.width * height / camera.height))
        camera = camera.resize((width, height), Image.Resampling.BILINEAR)

        position, yaw = ego_pose_from_carla(input_data, self.geo)
        speed = speed_from_carla(input_data)
        plan = getattr(self.inner, "last_plan", None)
        view = self.world
        bev = render_bev(
            position,
            yaw,
            actors=view.actors if view is not None else (),
            actor_offset=view.offset if view is not None else (0.0, 0.0),
            route_xy=self.route_xy,
            lanes=self.lanes,
            plan=plan,
            size_px=self.bev_px,
            range_m=self.range_m,
        )
        canvas = Image.new("RGB", (width + self.bev_px, height))
        canvas.paste(camera, (0, 0))
        canvas.paste(Image.fromarray(bev), (width, 0))

        steer, throttle, brake = (float(getattr(control, k)) for k in ("steer", "throttle", "brake"))
        lines = [
            f"t {timestamp:6.2f} s  v {speed:5.2f} m/s",
            f"steer {steer:+.2f} thr {throttle:.2f} brk {brake:.2f}",
            f"signal {Signal(plan.signal).name}  plan v {float(plan.speed):.1f}" if plan is not None else "no plan",
        ]
        draw = ImageDraw.Draw(canvas)
        font = _font(max(8, height // 26))
        text = "\n".join(lines)
        _, _, right, bottom = draw.multiline_textbbox((4, 3), text, font=font, spacing=2)
        draw.rectangle((0, 0, right + 4, bottom + 4), fill=(0, 0, 0))
        draw.multiline_text((4, 3), text, fill=(255, 255, 255), font=font, spacing=2)
        return np.asarray(canvas, dtype=np.uint8)
