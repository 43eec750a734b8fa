"""Typed batch containers shared by every part of lfp-lightning.

Shapes (the double-edge of PHP/LFP, paper Sec. III-A; docs/dataset_format.md):

* ``SensorBatch`` — what the network reads: images ``[B,V,3,H,W]`` uint8,
  intrinsics ``[B,V,3,3]``, camera-to-ego extrinsics ``[B,V,4,4]`` (metres),
  LiDAR ``[B,N_max,4]`` (x, y, z in the ego frame in metres, intensity) padded
  with zeros beyond ``lidar_counts[b]``, target point ``[B,2]`` (metres, ego
  frame), ego speed ``[B]`` (m/s) and, where the rig has its narrow signal
  camera, ``signal_image [B,3,H_s,W_s]`` uint8 (None otherwise).
* ``DoubleEdge`` — ground-truth lanes: ``points [B,N_d,2,P,3]`` (edge 0 left,
  edge 1 right, ``P = N_p/2``), point flags ``occ``/``plan`` ``[B,N_d,2,P]``,
  lane flags ``intersection``/``direction``/``valid`` ``[B,N_d]`` (bool).
* ``DoubleEdgeLogits`` — the same fields as predicted: float logits for every
  flag plus an ``exist`` logit per lane.
* ``DrivingLabels`` — a ``DoubleEdge`` plus the expert's target speed ``[B]``
  (m/s), the signal class ``[B]`` (long, see ``Signal``) and the kind of agent
  occupying each point ``occ_agent [B,N_d,2,P]`` (uint8, see ``Agent``).

A single dataset sample is a batch of one; ``collate_frames`` joins samples,
padding LiDAR and keeping the per-sample point counts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import torch
from torch import Tensor

from lfp_lightning.core.label_classes import Agent, Signal

__all__ = [
    "Agent",
    "DoubleEdge",
    "DoubleEdgeLogits",
    "DrivingLabels",
    "LFPBatch",
    "LFPOutput",
    "LaneMatch",
    "LidarDiagnostics",
    "SensorBatch",
    "Signal",
    "StepOutput",
    "collate_frames",
]


_FLOATS = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


def _fail(owner: str, name: str, message: str) -> None:
    raise ValueError(f"{owner}.{name}: {message}")


def _check(
    owner: str,
    name: str,
    value: Any,
    shape: Sequence[int | None],
    dtypes: Sequence[torch.dtype],
    dims: dict[str, int],
    labels: Sequence[str],
) -> None:
    """Check rank, named sizes, dtype and finiteness of one tensor field.

    ``labels`` names each axis (``"B"``, ``"V"``...); an axis seen before must
    keep its size, so mismatched batch sizes across fields are reported.
    """
    if not isinstance(value, Tensor):
        _fail(owner, name, f"expected a torch.Tensor, got {type(value).__name__}")
    expected = "[" + ",".join(labels) + "]"
    if value.dim() != len(shape):
        _fail(owner, name, f"expected rank {len(shape)} {expected}, got shape {list(value.shape)}")
    for axis, (label, fixed, actual) in enumerate(zip(labels, shape, value.shape, strict=True)):
        if fixed is not None and actual != fixed:
            _fail(owner, name, f"expected size {fixed} on axis {axis} of {expected}, got shape {list(value.shape)}")
        if fixed is None:
            seen = dims.setdefault(label, actual)
            if seen != actual:
                _fail(
                    owner,
                    name,
                    f"axis {axis} ({label}) has size {actual} but other fields have {label}={seen}"
                    f" (shape {list(value.shape)})",
                )
    if value.dtype not in dtypes:
        names = ", ".join(str(d).removeprefix("torch.") for d in dtypes)
        _fail(owner, name, f"expected dtype {names}, got {str(value.dtype).removeprefix('torch.')}")
    if value.dtype in _FLOATS:
        if torch.isnan(value).any():
            _fail(owner, name, f"contains NaN ({int(torch.isnan(value).sum())} values)")
        if torch.isinf(value).any():
            _fail(owner, name, f"contains inf ({int(torch.isinf(value).sum())} values)")


T = TypeVar("T")


def _map_tensors(obj: T, fn: Any) -> T:
    """Return a copy of dataclass ``obj`` with ``fn`` applied to every tensor field."""
    changes = {}
    for field in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, field.name)
        if isinstance(value, Tensor):
            changes[field.name] = fn(value)
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            changes[field.name] = _map_tensors(value, fn)
        elif isinstance(value, dict):
            changes[field.name] = {k: fn(v) if isinstance(v, Tensor) else v for k, v in value.items()}
    return dataclasses.replace(obj, **changes)  # type: ignore[type-var]


class _TensorContainer:
    """Mixin: ``.to(device)``, ``pin_memory()`` and the batch size."""

    def to(self: T, device: torch.device | str, non_blocking: bool = False) -> T:
        """Move every tensor field to ``device`` (dtypes kept)."""
        return _map_tensors(self, lambda t: t.to(device, non_blocking=non_blocking))

    def pin_memory(self: T) -> T:
        """Pinned-memory copy, used by ``DataLoader(pin_memory=True)``."""
        return _map_tensors(self, lambda t: t.pin_memory())


@dataclass
class SensorBatch(_TensorContainer):
    """Sensor inputs of ``B`` frames with ``V`` cameras (see module docstring)."""

    images: Tensor  # [B, V, 3, H, W] uint8
    intrinsics: Tensor  # [B, V, 3, 3] float, pixels
    extrinsics: Tensor  # [B, V, 4, 4] float, camera-to-ego, metres
    lidar: Tensor  # [B, N_max, 4] float, ego frame metres + intensity, zero-padded
    lidar_counts: Tensor  # [B] long, valid points per sample
    target_point: Tensor  # [B, 2] float, metres, ego frame
    ego_speed: Tensor  # [B] float, m/s
    signal_image: Tensor | None = None  # [B, 3, H_s, W_s] uint8: the rig's narrow signal camera, when it has one

    @property
    def batch_size(self) -> int:
        return int(self.images.shape[0])

    def validate(self) -> SensorBatch:
        """Raise ``ValueError`` naming the bad field; return ``self`` when valid."""
        o, d = "SensorBatch", dict[str, int]()
        _check(o, "images", self.images, (None, None, 3, None, None), (torch.uint8,), d, "BV3HW")
        _check(o, "intrinsics", self.intrinsics, (None, None, 3, 3), _FLOATS, d, "BV33")
        _check(o, "extrinsics", self.extrinsics, (None, None, 4, 4), _FLOATS, d, "BV44")
        _check(o, "lidar", self.lidar, (None, None, 4), _FLOATS, d, ("B", "N_max", "4"))
        _check(o, "lidar_counts", self.lidar_counts, (None,), (torch.int64, torch.int32), d, "B")
        _check(o, "target_point", self.target_point, (None, 2), _FLOATS, d, "B2")
        _check(o, "ego_speed", self.ego_speed, (None,), _FLOATS, d, "B")
        if self.signal_image is not None:
            _check(
                o, "signal_image", self.signal_image, (None, 3, None, None), (torch.uint8,), d, ("B", "3", "Hs", "Ws")
            )
        n_max = self.lidar.shape[1]
        if (self.lidar_counts < 0).any() or (self.lidar_counts > n_max).any():
            _fail(
                o,
                "lidar_counts",
                f"counts must lie in [0, {n_max}] (the LiDAR padding N_max), got {self.lidar_counts.tolist()}",
            )
        return self

    def lidar_mask(self) -> Tensor:
        """``[B, N_max]`` bool, True for real (non-padding) points."""
        index = torch.arange(self.lidar.shape[1], device=self.lidar.device)
        return index[None, :] < self.lidar_counts[:, None]


def _check_lanes(owner: str, obj: Any, flag_dtypes: Sequence[torch.dtype], d: dict[str, int]) -> None:
    _check(owner, "points", obj.points, (None, None, 2, None, 3), _FLOATS, d, ("B", "N_d", "2", "P", "3"))
    for name in ("occ", "plan"):
        _check(owner, name, getattr(obj, name), (None, None, 2, None), flag_dtypes, d, ("B", "N_d", "2", "P"))
    for name in ("intersection", "direction"):
        _check(owner, name, getattr(obj, name), (None, None), flag_dtypes, d, ("B", "N_d"))


@dataclass
class DoubleEdge(_TensorContainer):
    """Ground-truth double-edge lanes (booleans; docs/dataset_format.md)."""

    points: Tensor  # [B, N_d, 2, P, 3] float, metres, ego frame
    occ: Tensor  # [B, N_d, 2, P] bool
    plan: Tensor  # [B, N_d, 2, P] bool
    intersection: Tensor  # [B, N_d] bool
    direction: Tensor  # [B, N_d] bool
    valid: Tensor  # [B, N_d] bool

    def validate(self, owner: str = "DoubleEdge", dims: dict[str, int] | None = None) -> DoubleEdge:
        d = {} if dims is None else dims
        _check_lanes(owner, self, (torch.bool,), d)
        _check(owner, "valid", self.valid, (None, None), (torch.bool,), d, ("B", "N_d"))
        return self


@dataclass
class DoubleEdgeLogits(_TensorContainer):
    """Predicted double-edge: points in metres and logits for every flag."""

    points: Tensor  # [B, N_d, 2, P, 3] float, metres
    occ: Tensor  # [B, N_d, 2, P] logits
    plan: Tensor  # [B, N_d, 2, P] logits
    intersection: Tensor  # [B, N_d] logits
    direction: Tensor  # [B, N_d] logits
    exist: Tensor  # [B, N_d] logits

    def validate(self) -> DoubleEdgeLogits:
        d: dict[str, int] = {}
        _check_lanes("DoubleEdgeLogits", self, _FLOATS, d)
        _check("DoubleEdgeLogits", "exist", self.exist, (None, None), _FLOATS, d, ("B", "N_d"))
        return self


@dataclass
class DrivingLabels(_TensorContainer):
    """Everything a frame is supervised with."""

    lanes: DoubleEdge
    target_speed: Tensor  # [B] float, m/s (the expert's)
    signal: Tensor  # [B] long, Signal
    occ_agent: Tensor  # [B, N_d, 2, P] uint8, Agent

    @property
    def batch_size(self) -> int:
        return int(self.target_speed.shape[0])

    def validate(self) -> DrivingLabels:
        d: dict[str, int] = {}
        self.lanes.validate("DrivingLabels.lanes", d)
        _check("DrivingLabels", "target_speed", self.target_speed, (None,), _FLOATS, d, "B")
        _check("DrivingLabels", "signal", self.signal, (None,), (torch.int64,), d, "B")
        shape = ("B", "N_d", "2", "P")
        _check("DrivingLabels", "occ_agent", self.occ_agent, (None, None, 2, None), (torch.uint8,), d, shape)
        if ((self.signal < 0) | (self.signal > max(Signal))).any():
            _fail("DrivingLabels", "signal", f"classes must lie in [0, {int(max(Signal))}], got {self.signal.tolist()}")
        if (self.occ_agent > max(Agent)).any():
            _fail("DrivingLabels", "occ_agent", f"values must lie in [0, {int(max(Agent))}]")
        if not torch.equal(self.occ_agent > 0, self.lanes.occ):
            _fail("DrivingLabels", "occ_agent", "must be non-zero exactly where lanes.occ is True")
        return self


@dataclass
class LFPBatch(_TensorContainer):
    """One training/eval batch: sensors and (optionally) labels."""

    sensors: SensorBatch
    labels: DrivingLabels | None = None

    @property
    def batch_size(self) -> int:
        return self.sensors.batch_size

    def validate(self) -> LFPBatch:
        self.sensors.validate()
        if self.labels is not None:
            self.labels.validate()
            if self.labels.batch_size != self.sensors.batch_size:
                raise ValueError(
                    f"LFPBatch: labels have batch size {self.labels.batch_size}, sensors have {self.sensors.batch_size}"
                )
        return self


@dataclass
class LidarDiagnostics(_TensorContainer):
    """What the LiDAR branch reports about each frame's sweep and its lane-level sampling (paper Sec. III-C).

    ``kept_pillars`` is ``N_d*N_p`` unless the sweep has no point in range (then ``empty`` is True and it is 0).
    """

    empty: Tensor  # [B] bool, no point inside the BEV range
    points_in_range: Tensor  # [B] long, points inside the BEV range
    pillars: Tensor  # [B] long, non-empty pillars of the sweep (before sampling)
    kept_pillars: Tensor  # [B] long, ROI points that found a pillar (after sampling)
    unique_pillars: Tensor  # [B] long, distinct pillars among the kept ones
    roi_distance: Tensor  # [B, N_d, N_p] m, ROI point to its pillar's centre (0 where none was found)

    @property
    def batch_size(self) -> int:
        return int(self.empty.shape[0])


@dataclass
class LFPOutput(_TensorContainer):
    """What ``LFPNet.forward`` returns (paper Sec. III-B..E).

    ``lane_prior`` is the CLM's coarse ROI ``R_lane [B, N_d, N_p, 3]`` (metres,
    ego frame); its ``N_p`` axis is the left edge's ``P`` points then the right
    edge's, so ``lane_prior.view(B, N_d, 2, P, 3)`` lines up with
    ``lanes.points``. ``lane_weight`` is ``W_lane [B, N_d]`` in (0, 1).
    ``lane_prior_learned [B]`` is False for frames whose prior is not learned
    (ablation A's random prior: ``LFPLoss`` then trains neither ``L_roi`` nor
    ``L_W`` on them); None means learned everywhere. ``lidar`` holds the LiDAR
    branch's counts (None without one). ``aux`` holds optional diagnostics
    that nothing depends on, keyed by name (``LFPNet``: ``fusion_alpha``,
    ``fusion_beta`` ``[B, N_d]``).
    """

    lanes: DoubleEdgeLogits
    lane_prior: Tensor  # [B, N_d, N_p, 3] metres
    lane_weight: Tensor  # [B, N_d] in (0, 1)
    speed: Tensor  # [B] m/s
    signal: Tensor  # [B, 4] logits over Signal
    lane_prior_learned: Tensor | None = None  # [B] bool
    lidar: LidarDiagnostics | None = None
    aux: dict[str, Tensor] = dataclasses.field(default_factory=dict)

    @property
    def batch_size(self) -> int:
        return int(self.speed.shape[0])


@dataclass(frozen=True)
class LaneMatch:
    """Matched pairs for one batch: flat indices into the ``[B, N_d]`` lane slots.

    ``batch[k]``, ``pred[k]`` and ``gt[k]`` give the sample, the predicted slot
    and the ground-truth slot of the ``k``-th matched pair (all ``[K]`` long).
    """

    batch: Tensor
    pred: Tensor
    gt: Tensor

    @property
    def num_matched(self) -> int:
        return int(self.batch.numel())


@dataclass(frozen=True)
class StepOutput:
    """What ``LFPModule``'s validation and test steps return (a callback's ``outputs`` in ``on_*_batch_end``).

    ``match`` is the pairing the step's metrics scored ``output`` against ``batch.labels`` with (the loss's own
    with a ``HungarianMatcher``, see ``lfp_lightning.training.matching``).
    """

    output: LFPOutput
    batch: LFPBatch
    match: LaneMatch


def _cat(name: str, tensors: Sequence[Tensor]) -> Tensor:
    try:
        return torch.cat(list(tensors), dim=0)
    except RuntimeError as err:
        raise ValueError(f"collate_frames: cannot stack field {name!r}: {err}") from err


def _cat_dataclass(cls: type[T], items: Sequence[Any], prefix: str) -> T:
    values: dict[str, Any] = {}
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        parts = [getattr(item, field.name) for item in items]
        if dataclasses.is_dataclass(parts[0]):
            values[field.name] = _cat_dataclass(type(parts[0]), parts, f"{prefix}{field.name}.")
        else:
            values[field.name] = _cat(prefix + field.name, parts)
    return cls(**values)


def _collate_sensors(items: Sequence[SensorBatch]) -> SensorBatch:
    n_max = max(int(s.lidar_counts.max()) if s.lidar_counts.numel() else 0 for s in items)
    n_max = max(n_max, 1)
    lidar = []
    for s in items:
        padded = s.lidar.new_zeros((s.lidar.shape[0], n_max, 4))
        keep = min(n_max, s.lidar.shape[1])
        padded[:, :keep] = s.lidar[:, :keep]
        lidar.append(padded)
    has_signal = [s.signal_image is not None for s in items]
    if any(has_signal) and not all(has_signal):
        raise ValueError("collate_frames: some samples have a signal_image and some do not")
    names = [
        f.name
        for f in dataclasses.fields(SensorBatch)
        if f.name != "lidar" and (f.name != "signal_image" or all(has_signal))
    ]
    cat = {name: _cat(name, [getattr(s, name) for s in items]) for name in names}
    cat["lidar"] = torch.cat(lidar, dim=0)
    return SensorBatch(**cat)


def collate_frames(samples: Sequence[LFPBatch]) -> LFPBatch:
    """Join samples (each a batch, usually of one) into one ``LFPBatch``.

    LiDAR is re-padded to the largest count in the batch; ``lidar_counts`` is
    kept. Labels must be present in all samples or in none.
    """
    if len(samples) == 0:
        raise ValueError("collate_frames: got an empty list of samples")
    sensors = _collate_sensors([s.sensors for s in samples])
    has_labels = [s.labels is not None for s in samples]
    if any(has_labels) and not all(has_labels):
        raise ValueError("collate_frames: some samples have labels and some do not")
    labels = None
    if all(has_labels):
        labels = _cat_dataclass(DrivingLabels, [s.labels for s in samples], "labels.")
    return LFPBatch(sensors=sensors, labels=labels)
