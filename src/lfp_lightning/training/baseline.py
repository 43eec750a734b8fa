"""``lfp baseline``: a constant per-slot prior, scored by the same metrics as a trained LFP.

A model that has learned must beat a prediction that ignores its inputs.
``ConstantPrior.fit`` reads the training labels (labels only, no images) and
keeps, for each of the ``N_d`` nearest-first lane slots, the mean edge points
over the frames where the slot is valid, and as flags the majority value
(``occ``/``plan`` per point, ``intersection``/``direction`` per lane,
``exist`` = the slot is valid in more than half the frames); the speed is the
mean expert target speed and the signal the most frequent class. Its
``output(batch)`` is that same ``LFPOutput`` for every frame (booleans as
logits of ±10), so ``lfp_lightning.metrics.default_metrics()`` scores it
exactly as it scores a network.

    lfp baseline --train DATA [--train-split train] --test DATA2 [--test-split test] [--out FILE.json]
                 [--save PRIOR.npz]     (or --prior PRIOR.npz instead of --train)
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import sys
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from lfp_lightning.core.atomic import atomic_write
from lfp_lightning.core.structures import DoubleEdgeLogits, LFPBatch, LFPOutput, SensorBatch, Signal, collate_frames
from lfp_lightning.data.datamodule import resolve_splits
from lfp_lightning.data.dataset import LFPDataset
from lfp_lightning.data.format import DatasetFormatError, read_dataset_info, read_labels, read_route_meta
from lfp_lightning.data.format_schema import LANE_MARGIN_SHARE, MAX_SPEED_MPS, BevRange

__all__ = ["ConstantPrior", "ConstantPriorNet", "main"]

_LOGIT = 10.0


@dataclass(frozen=True)
class ConstantPrior:
    """Per-slot constants (numpy, no batch axis; ``P`` points per edge)."""

    points: np.ndarray  # [N_d, 2, P, 3] metres, mean over frames where the slot is valid
    occ: np.ndarray  # [N_d, 2, P] bool, majority
    plan: np.ndarray  # [N_d, 2, P] bool, majority
    intersection: np.ndarray  # [N_d] bool, majority
    direction: np.ndarray  # [N_d] bool, majority
    exist: np.ndarray  # [N_d] bool, slot valid in > 50 % of frames
    speed: float  # m/s
    signal: int  # Signal
    frames: int

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, bev: BevRange | None = None) -> None:
        """``ValueError`` unless the arrays fit each other (``N_d`` slots of ``P`` points), the flags are booleans,
        the points are finite metres inside ``bev`` (default: the model's box) widened as labels may be
        (``LANE_MARGIN_SHARE`` of its span; a mean of labels lies there too) and the scalars in label ranges."""
        points = np.asarray(self.points)
        if points.ndim != 4 or points.shape[1] != 2 or points.shape[3] != 3 or 0 in points.shape:
            raise ValueError(f"points: expected shape [N_d, 2, P, 3], got {list(points.shape)}")
        n_lanes, _, n_points, _ = points.shape
        shapes = {"occ": (n_lanes, 2, n_points), "plan": (n_lanes, 2, n_points)}
        shapes.update({name: (n_lanes,) for name in ("intersection", "direction", "exist")})
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name))
            if value.shape != shape or value.dtype != np.bool_:
                raise ValueError(
                    f"{name}: expected bool {list(shape)} (N_d={n_lanes}, P={n_points} from points), got "
                    f"{value.dtype} {list(value.shape)}"
                )
        if not np.isfinite(points).all():
            raise ValueError(f"points: {int((~np.isfinite(points)).sum())} values are NaN or infinite")
        box = bev or BevRange()
        for axis, (low, high) in enumerate((box.x, box.y, box.z)):
            values, margin = points[..., axis], LANE_MARGIN_SHARE * (high - low)
            if values.min() < low - margin or values.max() > high + margin:
                raise ValueError(
                    f"points: {'xyz'[axis]} spans {values.min():.1f}..{values.max():.1f} m, outside the BEV box "
                    f"{low:g}..{high:g} m by more than {margin:g} m"
                )
        if not (np.isfinite(self.speed) and 0.0 <= self.speed <= MAX_SPEED_MPS):
            raise ValueError(f"speed: expected 0..{MAX_SPEED_MPS:g} m/s, got {self.speed}")
        if not 0 <= self.signal < len(Signal):
            names = ", ".join(state.name.lower() for state in Signal)
            raise ValueError(f"signal: expected a class index 0..{len(Signal) - 1} ({names}), got {self.signal}")
        if self.frames < 1:
            raise ValueError(f"frames: expected >= 1 fitted frames, got {self.frames}")

    @classmethod
    def fit(cls, root: str | Path, routes: Sequence[str]) -> ConstantPrior:
        """Fit on the labels of ``routes`` of the dataset at ``root``."""
        info = read_dataset_info(root)
        sums: dict[str, np.ndarray] = {}
        valid_count = np.zeros(info.n_lanes)
        speeds: list[float] = []
        signals = np.zeros(len(Signal))
        frames = 0
        for route in routes:
            for index in range(int(read_route_meta(info, route)["num_frames"])):
                labels = read_labels(info, route, index)
                valid = labels["valid"].astype(bool)
                weight = valid.astype(np.float64)
                parts = {
                    "points": labels["points"] * weight[:, None, None, None],
                    "occ": labels["occ"] * weight[:, None, None],
                    "plan": labels["plan"] * weight[:, None, None],
                    "intersection": labels["intersection"] * weight,
                    "direction": labels["direction"] * weight,
                }
                for name, value in parts.items():
                    sums[name] = sums.get(name, 0.0) + value.astype(np.float64)
                valid_count += weight
                speeds.append(float(labels["target_speed"]))
                signals[int(labels["signal"])] += 1
                frames += 1
        if frames == 0:
            raise ValueError(f"ConstantPrior.fit: no frames in routes {list(routes)} of {root}")
        count = np.maximum(valid_count, 1.0)
        mean = {name: value / count.reshape((-1,) + (1,) * (value.ndim - 1)) for name, value in sums.items()}
        return cls(
            points=mean["points"].astype(np.float32),
            occ=mean["occ"] > 0.5,
            plan=mean["plan"] > 0.5,
            intersection=mean["intersection"] > 0.5,
            direction=mean["direction"] > 0.5,
            exist=valid_count / frames > 0.5,
            speed=float(np.mean(speeds)),
            signal=int(np.argmax(signals)),
            frames=frames,
        )

    def save(self, path: str | Path) -> None:
        """Write the constants to an ``.npz`` file (atomically)."""
        arrays = {k: np.asarray(v) for k, v in dataclasses.asdict(self).items()}
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)  # type: ignore[arg-type]  # numpy stubs read **kwds as allow_pickle
        atomic_write(path, lambda handle: handle.write(buffer.getvalue()))

    @classmethod
    def load(cls, path: str | Path) -> ConstantPrior:
        """Read constants written by ``save``, validated (``validate``); ``ValueError`` naming the file when it is
        not one or its values do not hold."""
        try:
            with np.load(path, allow_pickle=False) as archive:
                values = {name: archive[name] for name in archive.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
            raise ValueError(f"{path}: not a constant-prior file ({err})") from err
        names = {f.name for f in dataclasses.fields(cls)}
        if set(values) != names:
            raise ValueError(f"{path}: expected the arrays {sorted(names)}, found {sorted(values)}")
        scalars = {"speed": float, "signal": int, "frames": int}
        try:
            for name in scalars:
                if values[name].shape != () or values[name].dtype.kind not in "iuf":
                    raise ValueError(f"{name}: expected a number, got {values[name].dtype} {list(values[name].shape)}")
            return cls(**{k: scalars[k](v) if k in scalars else v for k, v in values.items()})
        except ValueError as err:
            raise ValueError(f"{path}: not a valid constant prior: {err}") from err

    def output(self, batch: LFPBatch) -> LFPOutput:
        """The constant prediction for every frame of ``batch``."""
        return self.output_for(batch.batch_size, batch.sensors.target_point.device)

    def output_for(self, b: int, device: torch.device) -> LFPOutput:
        """The constant prediction for ``b`` frames on ``device``."""

        def rep(array: np.ndarray, logits: bool = False) -> Tensor:
            value = torch.as_tensor(array, device=device)
            value = (value.float() * 2 - 1) * _LOGIT if logits else value.float()
            return value[None].expand(b, *value.shape).clone()

        points = rep(self.points)
        lanes = DoubleEdgeLogits(
            points=points,
            occ=rep(self.occ, True),
            plan=rep(self.plan, True),
            intersection=rep(self.intersection, True),
            direction=rep(self.direction, True),
            exist=rep(self.exist, True),
        )
        signal = torch.full((b, len(Signal)), -_LOGIT, device=device)
        signal[:, self.signal] = _LOGIT
        return LFPOutput(
            lanes=lanes,
            lane_prior=points.flatten(2, 3),
            lane_weight=torch.full(points.shape[:2], 0.5, device=device),
            speed=torch.full((b,), self.speed, device=device),
            signal=signal,
        )


class ConstantPriorNet(nn.Module):
    """The prior as a network: ``forward(sensors)`` ignores the sensors and returns ``prior.output_for(B)``,
    so ``LFPAgent`` drives it closed loop with the same interpreter and controller as a trained LFP."""

    def __init__(self, prior: ConstantPrior) -> None:
        super().__init__()
        self.prior = prior

    def forward(self, sensors: SensorBatch) -> LFPOutput:
        return self.prior.output_for(sensors.batch_size, sensors.target_point.device)


def score(prior: ConstantPrior, root: str | Path, routes: Sequence[str], batch_size: int = 16) -> dict[str, float]:
    """``default_metrics()`` of the constant prediction on ``routes`` of ``root``."""
    from lfp_lightning.metrics import default_metrics

    dataset = LFPDataset(root, routes)
    shape = (dataset.info.n_lanes, dataset.info.points_per_edge)
    if shape != prior.exist.shape + prior.points.shape[2:3]:
        raise ValueError(
            f"{root}: N_d={shape[0]} lanes with {shape[1]} points an edge, but the prior was fitted on "
            f"N_d={prior.exist.shape[0]} with {prior.points.shape[2]}"
        )
    metrics = default_metrics()
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, collate_fn=collate_frames)
    for batch in loader:
        metrics.update(prior.output(batch), batch)
    return {name: float(value) for name, value in metrics.compute().items()}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lfp baseline",
        description="Score a constant per-slot prior (fitted on training labels) with the project's metrics.",
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--train", type=Path, help="dataset whose labels give the prior")
    source.add_argument("--prior", type=Path, help="a prior saved with --save (instead of --train)")
    parser.add_argument("--train-split", default="train", help="split of --train to fit on (default train)")
    parser.add_argument("--test", required=True, type=Path, help="dataset to score on")
    parser.add_argument("--test-split", default="test", help="split of --test to score (default test)")
    parser.add_argument("--out", type=Path, default=None, help="write the metrics here as JSON (atomic)")
    parser.add_argument("--save", type=Path, default=None, help="also write the fitted prior here (.npz)")
    return parser


def _split(root: Path, split: str) -> list[str]:
    routes = resolve_splits(read_dataset_info(root))
    if split not in routes:
        raise ValueError(f"unknown split {split!r}; known: {sorted(routes)}")
    if not routes[split]:
        raise ValueError(f"{root}: the {split!r} split is empty (splits: {routes})")
    return routes[split]


def main(argv: Sequence[str] | None = None) -> int:
    """``lfp baseline``; 0 on success, 2 on bad arguments or data."""
    parser = _parser()
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exit_:
        return int(exit_.code or 0)
    from lfp_lightning.metrics import report_metrics

    try:
        if args.prior is not None:
            prior = ConstantPrior.load(args.prior)
        else:
            prior = ConstantPrior.fit(args.train, _split(args.train, args.train_split))
        if args.save is not None:
            prior.save(args.save)
        values = score(prior, args.test, _split(args.test, args.test_split))
    except (ValueError, DatasetFormatError) as err:
        print(f"lfp baseline: error: {err}", file=sys.stderr)
        return 2
    report_metrics(values, args.out, title=f"constant per-slot prior ({prior.frames} training frames)")
    return 0
