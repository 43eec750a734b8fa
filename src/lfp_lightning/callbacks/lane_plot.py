"""``LanePlotCallback``: the paper-style lane figure during validation (cf. paper Fig. "exp_vis").

Every ``every_n_batches`` validation batches, one frame of the batch is drawn,
from the ``StepOutput`` the validation step returns (``outputs``):

* each camera with the *predicted* lane edges projected into it
  (ego -> camera with the inverse of the stored camera-to-ego extrinsics,
  OpenCV pinhole intrinsics; points behind the camera dropped);
* a bird's-eye view (x forward up, y left to the left, metres) with the
  LiDAR points, the ground-truth edges (grey, dashed) and the predicted
  edges of lanes whose existence probability passes ``exist_threshold``
  (colours as in the paper: intersection blue, with-ego direction green,
  opposite direction red), predicted plan points yellow and occupied points
  orange, and the target point.

The figure goes to disk (``out_dir`` or ``<log_dir>/lane_plots``, one PNG per
plot, written atomically) and to every logger that takes images: Lightning's
``WandbLogger`` (``log_image``), ``TensorBoardLogger`` (``add_image``) and any
other logger with a ``log_image(key, images, step)`` method.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from lfp_lightning.callbacks.capture import step_output
from lfp_lightning.core.atomic import atomic_write
from lfp_lightning.core.structures import LFPBatch, LFPOutput
from lfp_lightning.data.format import BevRange

__all__ = ["LanePlotCallback", "figure_to_array", "lane_figure", "project_to_camera"]

_VIEW_NAMES = ("front", "left", "right", "rear")
_VIEW_CELLS = ((0, 0), (1, 0), (1, 1), (0, 1))  # (row, column) of each view: front | rear over left | right
_BEV_X = BevRange().x  # metres, the dataset format's default BEV range
_BEV_Y = BevRange().y
_COLOURS = {"intersection": "tab:blue", "with": "tab:green", "against": "tab:red", "plan": "gold", "occ": "orange"}


def project_to_camera(
    points: NDArray[np.float64],
    intrinsics: NDArray[np.float64],
    extrinsics: NDArray[np.float64],
    min_depth: float = 0.5,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Ego-frame points ``[N, 3]`` (m) -> pixels ``[N, 2]`` and a ``[N]`` mask of points in front of the camera.

    ``extrinsics`` is the 4×4 camera-to-ego transform (OpenCV camera: x right,
    y down, z forward), ``intrinsics`` the 3×3 pinhole matrix (pixels).
    """
    ego_to_camera = np.linalg.inv(extrinsics)
    homogeneous = np.concatenate([points, np.ones((len(points), 1))], axis=1)
    camera = (ego_to_camera @ homogeneous.T).T[:, :3]
    in_front = camera[:, 2] > min_depth
    pixels = (intrinsics @ camera.T).T
    depth = np.where(in_front, pixels[:, 2], 1.0)
    return pixels[:, :2] / depth[:, None], in_front


def _numpy(tensor: torch.Tensor) -> NDArray[Any]:
    return tensor.detach().float().cpu().numpy() if tensor.is_floating_point() else tensor.detach().cpu().numpy()


def _lane_colour(intersection_prob: float, direction_prob: float) -> str:
    if intersection_prob > 0.5:
        return _COLOURS["intersection"]
    return _COLOURS["with"] if direction_prob > 0.5 else _COLOURS["against"]


def _draw_camera(ax: Axes, image: NDArray[Any], k: NDArray[Any], t: NDArray[Any], lanes: list[tuple[Any, str]]) -> None:
    height, width = image.shape[:2]
    ax.imshow(image)
    for edges, colour in lanes:
        for edge in edges:  # [P, 3]
            uv, ok = project_to_camera(edge.astype(np.float64), k.astype(np.float64), t.astype(np.float64))
            if ok.sum() >= 2:
                ax.plot(uv[ok, 0], uv[ok, 1], "-", color=colour, linewidth=1.5)
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)
    ax.set_xticks([])
    ax.set_yticks([])


def lane_figure(batch: LFPBatch, output: LFPOutput, index: int = 0, exist_threshold: float = 0.5) -> Figure:
    """Cameras with projected predicted lanes and a BEV of GT vs prediction for frame ``index``."""
    if not 0 <= index < batch.batch_size:
        raise ValueError(f"lane_figure: index must lie in [0, {batch.batch_size}), got {index}")
    s = batch.sensors
    pred = output.lanes
    exist = torch.sigmoid(pred.exist[index].detach().float()).cpu().numpy()
    inter = torch.sigmoid(pred.intersection[index].detach().float()).cpu().numpy()
    direction = torch.sigmoid(pred.direction[index].detach().float()).cpu().numpy()
    plan = torch.sigmoid(pred.plan[index].detach().float()).cpu().numpy()
    occ = torch.sigmoid(pred.occ[index].detach().float()).cpu().numpy()
    points = _numpy(pred.points[index])  # [N_d, 2, P, 3]
    kept = [i for i in range(points.shape[0]) if exist[i] > exist_threshold]
    lanes = [(points[i], _lane_colour(float(inter[i]), float(direction[i]))) for i in kept]

    views = s.images.shape[1]
    cols = max(1, (views + 1) // 2)
    fig = Figure(figsize=(3.2 * cols + 3.4, 4.6), dpi=80)
    grid = fig.add_gridspec(2, cols + 1, width_ratios=[1.0] * cols + [0.9])
    for v in range(views):
        row, col = _VIEW_CELLS[v] if views == len(_VIEW_NAMES) else (v % 2, v // 2)
        ax = fig.add_subplot(grid[row, col])
        image = _numpy(s.images[index, v].permute(1, 2, 0)).astype(np.uint8)
        _draw_camera(ax, image, _numpy(s.intrinsics[index, v]), _numpy(s.extrinsics[index, v]), lanes)
        ax.set_title(_VIEW_NAMES[v] if views == len(_VIEW_NAMES) else f"view {v}", fontsize=8)

    bev = fig.add_subplot(grid[:, cols])
    count = int(s.lidar_counts[index])
    lidar = _numpy(s.lidar[index, :count])
    if count:
        bev.scatter(lidar[:, 1], lidar[:, 0], s=0.3, c="0.7", linewidths=0)
    if batch.labels is not None:
        gt = batch.labels.lanes
        gt_points = _numpy(gt.points[index])
        for lane in np.flatnonzero(_numpy(gt.valid[index])):
            for edge in gt_points[lane]:
                bev.plot(edge[:, 1], edge[:, 0], "--", color="0.35", linewidth=1.0)
    for i in kept:
        colour = _lane_colour(float(inter[i]), float(direction[i]))
        for e, edge in enumerate(points[i]):
            bev.plot(edge[:, 1], edge[:, 0], "-", color=colour, linewidth=1.4)
            on_plan, occupied = plan[i, e] > 0.5, occ[i, e] > 0.5
            bev.scatter(edge[on_plan, 1], edge[on_plan, 0], s=9, c=_COLOURS["plan"], zorder=3)
            bev.scatter(edge[occupied, 1], edge[occupied, 0], s=9, c=_COLOURS["occ"], marker="s", zorder=3)
    target = _numpy(s.target_point[index])
    bev.scatter([target[1]], [target[0]], marker="*", s=60, c="k", zorder=4)
    bev.set_xlim(_BEV_Y[1], _BEV_Y[0])  # y to the left is drawn on the left
    bev.set_ylim(*_BEV_X)
    bev.set_aspect("equal")
    bev.set_xlabel("y (m, left)", fontsize=8)
    bev.set_ylabel("x (m, forward)", fontsize=8)
    bev.set_title(f"BEV: GT dashed, {len(kept)} predicted lanes", fontsize=8)
    bev.tick_params(labelsize=7)
    fig.tight_layout()
    return fig


def figure_to_array(fig: Figure) -> NDArray[np.uint8]:
    """``[H, W, 3]`` uint8 RGB render of a matplotlib figure (Agg, no display needed)."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _write_png_atomically(image: NDArray[np.uint8], path: Path) -> None:
    from PIL import Image

    atomic_write(path, lambda handle: Image.fromarray(image).save(handle, format="PNG"))


def log_image_to_loggers(trainer: Trainer, key: str, image: NDArray[np.uint8]) -> list[str]:
    """Send ``image [H, W, 3]`` to every logger of ``trainer`` that takes images; return their class names."""
    from lightning.pytorch.loggers import TensorBoardLogger

    sent = []
    for logger in trainer.loggers:
        if isinstance(logger, TensorBoardLogger):
            logger.experiment.add_image(key, image, global_step=trainer.global_step, dataformats="HWC")
        elif callable(log_image := getattr(logger, "log_image", None)):
            log_image(key=key, images=[image], step=trainer.global_step)
        else:
            continue
        sent.append(type(logger).__name__)
    return sent


class LanePlotCallback(Callback):
    """Draw ``lane_figure`` every ``every_n_batches`` validation batches; save it and log it.

    Args:
        every_n_batches: plot batches whose index is a multiple of this.
        out_dir: folder for the PNGs (default ``<trainer.log_dir>/lane_plots``).
        sample_index: which frame of the batch to draw.
        exist_threshold: existence probability above which a predicted lane is drawn.
        key: name under which loggers receive the image.
    """

    def __init__(
        self,
        every_n_batches: int = 50,
        out_dir: str | os.PathLike[str] | None = None,
        sample_index: int = 0,
        exist_threshold: float = 0.5,
        key: str = "val_lane_plot",
    ) -> None:
        if every_n_batches <= 0:
            raise ValueError(f"LanePlotCallback: every_n_batches must be > 0, got {every_n_batches}")
        if not 0.0 <= exist_threshold <= 1.0:
            raise ValueError(f"LanePlotCallback: exist_threshold must lie in [0, 1], got {exist_threshold}")
        self.every_n_batches = every_n_batches
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.sample_index = sample_index
        self.exist_threshold = exist_threshold
        self.key = key
        self.saved: list[Path] = []

    def _folder(self, trainer: Trainer) -> Path:
        if self.out_dir is not None:
            return self.out_dir
        return Path(trainer.log_dir or trainer.default_root_dir) / "lane_plots"

    def on_validation_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        step = step_output(outputs)
        if trainer.sanity_checking or batch_idx % self.every_n_batches or step is None or not trainer.is_global_zero:
            return
        index = min(self.sample_index, step.batch.batch_size - 1)
        image = figure_to_array(lane_figure(step.batch, step.output, index, self.exist_threshold))
        name = f"{self.key}_epoch{trainer.current_epoch:03d}_step{trainer.global_step:06d}_batch{batch_idx:04d}.png"
        path = self._folder(trainer) / name
        _write_png_atomically(image, path)
        self.saved.append(path)
        log_image_to_loggers(trainer, self.key, image)
