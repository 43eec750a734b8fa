"""Validation, device moves and collation of the batch structures."""

from __future__ import annotations

import pytest
import torch

from lfp_lightning.core.structures import (
    Agent,
    DoubleEdge,
    DrivingLabels,
    LFPBatch,
    SensorBatch,
    Signal,
    collate_frames,
)


def make_sensors(b: int = 2, v: int = 4, n: int = 10, signal: bool = True) -> SensorBatch:
    return SensorBatch(
        images=torch.zeros(b, v, 3, 8, 16, dtype=torch.uint8),
        intrinsics=torch.eye(3).expand(b, v, 3, 3).clone(),
        extrinsics=torch.eye(4).expand(b, v, 4, 4).clone(),
        lidar=torch.randn(b, n, 4),
        lidar_counts=torch.full((b,), n, dtype=torch.long),
        target_point=torch.zeros(b, 2),
        ego_speed=torch.zeros(b),
        signal_image=torch.zeros(b, 3, 12, 12, dtype=torch.uint8) if signal else None,
    )


def make_labels(b: int = 2, n_d: int = 3, p: int = 4) -> DrivingLabels:
    lanes = DoubleEdge(
        points=torch.randn(b, n_d, 2, p, 3),
        occ=torch.zeros(b, n_d, 2, p, dtype=torch.bool),
        plan=torch.zeros(b, n_d, 2, p, dtype=torch.bool),
        intersection=torch.zeros(b, n_d, dtype=torch.bool),
        direction=torch.ones(b, n_d, dtype=torch.bool),
        valid=torch.ones(b, n_d, dtype=torch.bool),
    )
    return DrivingLabels(
        lanes=lanes,
        target_speed=torch.zeros(b),
        signal=torch.zeros(b, dtype=torch.long),
        occ_agent=torch.zeros(b, n_d, 2, p, dtype=torch.uint8),
    )


def test_valid_structures_pass_unchanged() -> None:
    batch = LFPBatch(make_sensors(), make_labels())
    fields = {name: getattr(batch.sensors, name) for name in batch.sensors.__dataclass_fields__}
    copies = {name: value.clone() for name, value in fields.items()}
    assert batch.validate() is batch and batch.batch_size == 2
    for name, value in fields.items():  # validate() neither replaces nor changes a tensor
        assert getattr(batch.sensors, name) is value and torch.equal(value, copies[name])


def test_values_on_the_edges_of_their_ranges_are_valid() -> None:
    sensors = make_sensors(n=10)
    sensors.lidar_counts = torch.tensor([0, 10], dtype=torch.int32)  # no point and every padded slot, int32 too
    labels = make_labels(n_d=3, p=4)
    labels.signal = torch.tensor([0, int(max(Signal))])
    labels.lanes.occ[1, 2, 1, 3] = True  # the last point of the last lane, with the largest agent class
    labels.occ_agent[1, 2, 1, 3] = int(max(Agent))
    assert LFPBatch(sensors, labels).validate().sensors.lidar_mask().sum().item() == 10


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("images", torch.zeros(2, 4, 8, 16, dtype=torch.uint8), r"SensorBatch\.images: expected rank 5"),
        ("images", torch.zeros(2, 4, 3, 8, 16), r"SensorBatch\.images: expected dtype uint8, got float32"),
        ("images", torch.zeros(2, 4, 1, 8, 16, dtype=torch.uint8), r"expected size 3 on axis 2"),
        ("intrinsics", torch.full((2, 4, 3, 3), float("nan")), r"SensorBatch\.intrinsics: contains NaN"),
        ("lidar", torch.full((2, 10, 4), float("inf")), r"SensorBatch\.lidar: contains inf"),
        ("target_point", torch.zeros(3, 2), r"SensorBatch\.target_point: axis 0 \(B\) has size 3 but other fields"),
        ("extrinsics", torch.eye(4).expand(2, 5, 4, 4).clone(), r"SensorBatch\.extrinsics: axis 1 \(V\) has size 5"),
        ("lidar_counts", torch.tensor([10, 11]), r"SensorBatch\.lidar_counts: counts must lie in \[0, 10\]"),
        ("lidar_counts", torch.tensor([10.0, 1.0]), r"SensorBatch\.lidar_counts: expected dtype int64, int32"),
        ("ego_speed", [0.0, 0.0], r"SensorBatch\.ego_speed: expected a torch\.Tensor, got list"),
    ],
)
def test_sensor_batch_rejects_bad_fields(field: str, value: object, message: str) -> None:
    sensors = make_sensors()
    setattr(sensors, field, value)
    with pytest.raises(ValueError, match=message):
        sensors.validate()


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("lanes", "points"), torch.randn(2, 3, 2, 4, 2), r"DrivingLabels\.lanes\.points: expected size 3 on axis 4"),
        (("lanes", "points"), torch.full((2, 3, 2, 4, 3), float("nan")), r"lanes\.points: contains NaN"),
        (("lanes", "occ"), torch.zeros(2, 3, 2, 5, dtype=torch.bool), r"lanes\.occ: axis 3 \(P\) has size 5"),
        (("lanes", "valid"), torch.ones(2, 3), r"lanes\.valid: expected dtype bool, got float32"),
        (("lanes", "intersection"), torch.zeros(2, 4, dtype=torch.bool), r"intersection: axis 1 \(N_d\) has size 4"),
        (("signal",), torch.tensor([0, 7]), r"DrivingLabels\.signal: classes must lie in \[0, 3\]"),
        (("signal",), torch.zeros(2), r"DrivingLabels\.signal: expected dtype int64"),
        (("target_speed",), torch.zeros(5), r"target_speed: axis 0 \(B\) has size 5"),
        (("occ_agent",), torch.ones(2, 3, 2, 4, dtype=torch.uint8), r"occ_agent: must be non-zero exactly where"),
    ],
)
def test_labels_reject_bad_fields(path: tuple[str, ...], value: object, message: str) -> None:
    labels = make_labels()
    owner = labels.lanes if path[0] == "lanes" else labels
    setattr(owner, path[-1], value)
    with pytest.raises(ValueError, match=message):
        labels.validate()


def test_batch_rejects_mismatched_label_batch() -> None:
    with pytest.raises(ValueError, match="labels have batch size 3, sensors have 2"):
        LFPBatch(make_sensors(b=2), make_labels(b=3)).validate()


def test_to_moves_every_tensor_and_keeps_dtypes() -> None:
    batch = LFPBatch(make_sensors(), make_labels()).to("meta")
    assert batch.sensors.images.device.type == "meta"
    assert batch.labels is not None and batch.labels.lanes.points.device.type == "meta"
    assert batch.sensors.images.dtype == torch.uint8 and batch.labels.signal.dtype == torch.long


def test_collate_pads_lidar_and_keeps_counts() -> None:
    a = make_sensors(b=1, n=5)
    b = make_sensors(b=1, n=9)
    b.lidar_counts = torch.tensor([7])
    out = collate_frames([LFPBatch(a, make_labels(b=1)), LFPBatch(b, make_labels(b=1))]).validate()
    assert out.sensors.lidar.shape == (2, 7, 4)
    assert out.sensors.lidar_counts.tolist() == [5, 7]
    assert torch.equal(out.sensors.lidar[0, :5], a.lidar[0])
    assert torch.all(out.sensors.lidar[0, 5:] == 0)
    assert torch.equal(out.sensors.lidar[1], b.lidar[0, :7])
    assert out.sensors.lidar_mask().sum().item() == 12
    assert out.labels is not None and out.labels.lanes.points.shape == (2, 3, 2, 4, 3)


def test_collate_rejects_mixed_labels_and_empty() -> None:
    with pytest.raises(ValueError, match="some samples have labels"):
        collate_frames([LFPBatch(make_sensors(b=1)), LFPBatch(make_sensors(b=1), make_labels(b=1))])
    with pytest.raises(ValueError, match="empty list"):
        collate_frames([])


def test_signal_image_is_optional_checked_and_collated() -> None:
    assert make_sensors(signal=False).validate().signal_image is None
    bad = make_sensors()
    bad.signal_image = torch.zeros(3, 3, 12, 12, dtype=torch.uint8)  # batch of 3 beside 2
    with pytest.raises(ValueError, match="signal_image"):
        bad.validate()
    bad.signal_image = torch.zeros(2, 3, 12, 12)
    with pytest.raises(ValueError, match=r"signal_image.*dtype"):
        bad.validate()
    joined = collate_frames([LFPBatch(make_sensors(b=1)), LFPBatch(make_sensors(b=2))])
    assert joined.sensors.signal_image is not None and joined.sensors.signal_image.shape == (3, 3, 12, 12)
    with pytest.raises(ValueError, match="some samples have a signal_image"):
        collate_frames([LFPBatch(make_sensors(b=1)), LFPBatch(make_sensors(b=1, signal=False))])
