"""``lfp show DIR --frame ROUTE/INDEX --out FILE.png``: one dataset frame, cameras and bird's-eye view.

Left: the four camera images with the ground-truth double-edge lanes
projected through the stored intrinsics ``K`` and camera-to-ego extrinsics
``T`` (``dataset.json``), so a wrong calibration or a label/sensor mismatch
is visible at a glance. Right: the bird's-eye view (ego frame, x forward up,
y left to the left) with the LiDAR points (grey, darker is higher) and the
lanes. Colours follow the paper's qualitative figures (Sec. IV): lanes in a
junction blue, lanes running with the ego green, other lanes grey; points
occupied by an agent orange, points on the planned route yellow (plan is
drawn over occupancy); the target point is a red star.

Reads any format-v1 dataset (``lfp_lightning.data.format``); writes the PNG
atomically.
"""

from __future__ import annotations

import argparse
import io
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from lfp_lightning.core.atomic import atomic_write
from lfp_lightning.core.label_classes import Signal
from lfp_lightning.data.format import (
    DatasetFormatError,
    DatasetInfo,
    FrameRecord,
    read_dataset_info,
    read_frame,
    read_route_meta,
)
from lfp_lightning.data.rig import CameraSpec

__all__ = ["COLORS", "lane_colour", "main", "project_to_image", "render_frame_figure"]

COLORS = {
    "intersection": "#1f5bff",  # blue
    "direction": "#19b34a",  # green
    "other": "#8c8c8c",  # grey
    "occ": "#ff8c00",  # orange
    "plan": "#ffd700",  # yellow
    "target": "#e0102a",
}


def lane_colour(intersection: bool, direction: bool) -> str:
    """Line colour of a lane: junction lanes blue (first), lanes heading with the ego green, others grey."""
    if intersection:
        return COLORS["intersection"]
    return COLORS["direction"] if direction else COLORS["other"]


def project_to_image(
    camera: CameraSpec, points_ego: NDArray[np.floating[Any]]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Pixels ``[M, 2]`` (OpenCV: u right, v down, pixel centres at integers) of ego points ``[M, 3]``.

    The mask is True where the point lies at least 0.5 m in front of the camera (its pixel is meaningful).
    """
    ego_to_camera = np.linalg.inv(camera.extrinsics)
    points = np.asarray(points_ego, dtype=np.float64)
    in_camera = points @ ego_to_camera[:3, :3].T + ego_to_camera[:3, 3]
    depth = in_camera[:, 2]
    front = depth > 0.5
    pixels = in_camera @ camera.intrinsics.T
    uv = pixels[:, :2] / np.where(front, depth, 1.0)[:, None]
    return uv, front


def _parse_frame(spec: str) -> tuple[str, int]:
    route, sep, index = spec.rpartition("/")
    if not sep or not route or not index.isdigit():
        raise ValueError(f"--frame: expected ROUTE/INDEX such as route_0000/3, got {spec!r}")
    return route, int(index)


def _edges(frame: FrameRecord) -> list[tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.bool_], str]]:
    """Per valid lane edge: points ``[P, 3]``, occ ``[P]``, plan ``[P]`` and the lane's line colour."""
    edges = []
    for lane in np.nonzero(frame.valid)[0][::-1]:  # nearest lane last, so it is drawn on top
        colour = lane_colour(bool(frame.intersection[lane]), bool(frame.direction[lane]))
        for side in (0, 1):
            edges.append((frame.points[lane, side], frame.occ[lane, side], frame.plan[lane, side], colour))
    return edges


def _draw_camera(ax: Any, camera: CameraSpec, image: NDArray[np.uint8], frame: FrameRecord) -> None:
    ax.imshow(image, extent=(-0.5, camera.width - 0.5, camera.height - 0.5, -0.5), interpolation="nearest")
    for points, occ, plan, colour in _edges(frame):
        uv, front = project_to_image(camera, points)
        runs = np.split(np.arange(len(points)), np.nonzero(~front)[0])  # break the line where it passes behind
        for run in runs:
            run = run[front[run]]
            if len(run) >= 2:
                ax.plot(uv[run, 0], uv[run, 1], color=colour, linewidth=1.2)
        for flags, key in ((occ & ~plan, "occ"), (plan, "plan")):
            keep = flags & front
            ax.scatter(uv[keep, 0], uv[keep, 1], s=7, color=COLORS[key], zorder=3, linewidths=0)
    ax.set_xlim(-0.5, camera.width - 0.5)
    ax.set_ylim(camera.height - 0.5, -0.5)
    ax.set_title(camera.name, fontsize=9)
    ax.axis("off")


def _draw_bev(ax: Any, info: DatasetInfo, frame: FrameRecord) -> None:
    bev = info.bev_range
    lidar = frame.lidar
    inside = (
        (lidar[:, 0] >= bev.x[0]) & (lidar[:, 0] <= bev.x[1]) & (lidar[:, 1] >= bev.y[0]) & (lidar[:, 1] <= bev.y[1])
    )
    pts = lidar[inside]
    ax.scatter(-pts[:, 1], pts[:, 0], s=0.6, c=pts[:, 2], cmap="Greys", vmin=bev.z[0], vmax=bev.z[1] / 2,
               linewidths=0, rasterized=True)  # fmt: skip
    for points, occ, plan, colour in _edges(frame):
        ax.plot(-points[:, 1], points[:, 0], color=colour, linewidth=1.4)
        for flags, key in ((occ & ~plan, "occ"), (plan, "plan")):
            ax.scatter(-points[flags, 1], points[flags, 0], s=10, color=COLORS[key], zorder=3, linewidths=0)
    ego = np.array([[2.3, 0.95], [2.3, -0.95], [-2.3, -0.95], [-2.3, 0.95], [2.3, 0.95]])
    ax.fill(-ego[:, 1], ego[:, 0], color="black", alpha=0.8)
    target = frame.target_point
    ax.scatter([-target[1]], [target[0]], marker="*", s=120, color=COLORS["target"], zorder=4)
    ax.set_xlim(-bev.y[1], -bev.y[0])
    ax.set_ylim(*bev.x)
    ax.set_aspect("equal")
    ax.set_xlabel("−y (m, left ← → right)", fontsize=8)
    ax.set_ylabel("x (m, forward)", fontsize=8)
    ax.tick_params(labelsize=7)
    handles = [
        Line2D([], [], color=COLORS["intersection"], label="intersection"),
        Line2D([], [], color=COLORS["direction"], label="direction"),
        Line2D([], [], color=COLORS["other"], label="other lane"),
        Line2D([], [], color=COLORS["occ"], marker="o", linestyle="", label="occupied"),
        Line2D([], [], color=COLORS["plan"], marker="o", linestyle="", label="plan"),
        Line2D([], [], color=COLORS["target"], marker="*", linestyle="", label="target point"),
    ]
    ax.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.85)


def render_frame_figure(info: DatasetInfo, route: str, index: int) -> Figure:
    """The figure of frame ``index`` of ``route`` (cameras with lanes left, BEV right)."""
    meta = read_route_meta(info, route)
    if not 0 <= index < int(meta["num_frames"]):
        raise ValueError(f"--frame: route {route!r} has frames 0..{int(meta['num_frames']) - 1}, got {index}")
    frame = read_frame(info, route, index)
    cameras = info.rig.cameras
    figure = plt.figure(figsize=(14, 5.4), dpi=110)
    grid = figure.add_gridspec(2, 3, width_ratios=[1, 1, 0.8], wspace=0.08, hspace=0.15)
    figure.subplots_adjust(left=0.01, right=0.99, top=0.9, bottom=0.09)
    for slot, camera in enumerate(cameras[:4]):
        _draw_camera(figure.add_subplot(grid[slot // 2, slot % 2]), camera, frame.images[camera.name], frame)
    _draw_bev(figure.add_subplot(grid[:, 2]), info, frame)
    signal = Signal(int(frame.signal)).name.lower()
    figure.suptitle(
        f"{route} frame {index} · {meta.get('town', '?')} · {meta.get('weather', '?')} · "
        f"speed {frame.ego_speed:.1f} m/s (target {frame.target_speed:.1f}) · signal {signal} · "
        f"{int(frame.valid.sum())} lanes · {len(frame.lidar)} LiDAR points",
        fontsize=10,
    )
    return figure


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lfp show", description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, help="dataset folder (format v1)")
    parser.add_argument("--frame", required=True, help="ROUTE/INDEX, e.g. route_0000/3")
    parser.add_argument("--out", required=True, type=Path, help="output PNG file")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``lfp show``; returns the exit status (2 with a message on bad input)."""
    args = _parser().parse_args(argv)
    try:
        route, index = _parse_frame(args.frame)
        if args.out.suffix.lower() != ".png":
            raise ValueError(f"--out: expected a .png file, got {str(args.out)!r}")
        info = read_dataset_info(args.dataset)
        if route not in {r["name"] for r in info.routes} and not (info.root / route / "meta.json").is_file():
            known = ", ".join(r["name"] for r in info.routes[:5]) or "none"
            raise ValueError(f"--frame: no route {route!r} in {info.root} (routes: {known}...)")
        figure = render_frame_figure(info, route, index)
        buffer = io.BytesIO()
        figure.savefig(buffer, format="png")
        plt.close(figure)
        try:
            atomic_write(args.out, lambda handle: handle.write(buffer.getvalue()))
        except OSError as err:
            raise ValueError(f"--out: cannot write {str(args.out)!r} ({err.strerror})") from err
    except (ValueError, DatasetFormatError) as err:
        print(f"lfp show: {err}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
