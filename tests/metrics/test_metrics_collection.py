"""default_metrics(): keys, prefixes, agreement with the single metrics; speed/signal; the table and JSON writer."""

from __future__ import annotations

import io
import json
import math

import pytest
import torch

from lfp_lightning.metrics import (
    AttributeF1,
    DrivingScoreProxy,
    LanePointL1,
    PlanLateralError,
    SignalAccuracy,
    SignalRecall,
    SpeedError,
    default_metrics,
    format_metric_table,
    report_metrics,
    write_metrics_json,
)
from metrics_helpers import random_pair, road_pair

KEYS = {
    "lane_l1", "lane_l1_x", "lane_l1_y", "lane_l1_z", "lane_l1_near", "lane_l1_far", "lane_l1_along", "lane_l1_across",
    "plan_lat_5m", "plan_lat_10m", "plan_lat_20m", "plan_missing",
    "f1_intersection", "f1_direction", "f1_occupancy", "f1_plan", "f1_existence",
    "RC_proxy", "IS_proxy", "DS_proxy", "rate_collision_vehicle", "rate_collision_pedestrian", "rate_red_light",
    "rate_off_lane", "off_lane_share", "speed_mae", "signal_acc",
    "signal_recall_none", "signal_recall_green", "signal_recall_yellow", "signal_recall_red",
}  # fmt: skip


def _batches():
    return [random_pair(1, batch=2), road_pair(2, batch=3)]


def test_collection_keys_and_values_match_the_single_metrics():
    collection = default_metrics().clone(prefix="val_")
    singles = [LanePointL1(), AttributeF1(), DrivingScoreProxy(), PlanLateralError(), SpeedError(), SignalAccuracy()]
    singles.append(SignalRecall())
    for output, batch in _batches():
        collection.update(output, batch)
        for metric in singles:
            metric.update(output, batch)
    result = collection.compute()
    assert set(result) == {f"val_{k}" for k in KEYS}
    expected = {}
    for metric, name in zip(singles, ["", "", "", "", "speed_mae", "signal_acc", ""], strict=True):
        value = metric.compute()
        expected.update(value if isinstance(value, dict) else {name: value})
    for key, value in expected.items():
        assert torch.equal(result[f"val_{key}"], value) or (value.isnan() and result[f"val_{key}"].isnan()), key


def test_speed_and_signal_against_loops():
    batches = _batches()
    abs_err, correct, n = 0.0, 0, 0
    for output, batch in batches:
        for b in range(output.batch_size):
            abs_err += abs(float(output.speed[b]) - float(batch.labels.target_speed[b]))
            logits = output.signal[b].tolist()
            correct += logits.index(max(logits)) == int(batch.labels.signal[b])
            n += 1
    speed, signal = SpeedError(), SignalAccuracy()
    for output, batch in batches:
        speed.update(output, batch)
        signal.update(output, batch)
    assert float(speed.compute()) == pytest.approx(abs_err / n)
    assert float(signal.compute()) == pytest.approx(correct / n)
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert math.isnan(float(SpeedError().compute())) and math.isnan(float(SignalAccuracy().compute()))


def test_metadata_for_lightning():
    assert LanePointL1.higher_is_better is False and SpeedError.higher_is_better is False
    for cls in (LanePointL1, AttributeF1, DrivingScoreProxy, SpeedError, SignalAccuracy):
        assert cls.full_state_update is False and cls.is_differentiable is False


def test_forward_returns_batch_values_and_accumulates():
    collection = default_metrics()
    (o1, b1), (o2, b2) = _batches()
    step = collection(o1, b1)
    assert set(step) == KEYS
    collection(o2, b2)
    both = default_metrics()
    both.update(o1, b1)
    both.update(o2, b2)
    total, expected = collection.compute(), both.compute()
    for key in KEYS:
        assert torch.allclose(total[key], expected[key], equal_nan=True), key


def test_table_and_json(tmp_path):
    results = {"val_lane_l1": torch.tensor(0.123456), "val_f1_plan": float("nan"), "val_signal_acc": 1}
    table = format_metric_table(results, title="test (held-out town)")
    assert "val_lane_l1" in table and "0.1235" in table and "n/a" in table and "1.0000" in table
    stream = io.StringIO()
    path = tmp_path / "out" / "metrics.json"
    printed = report_metrics(results, path, title="test", stream=stream, extra={"ckpt": "last.ckpt"})
    assert stream.getvalue().strip() == printed
    data = json.loads(path.read_text())
    assert data == {"metrics": {"val_lane_l1": pytest.approx(0.123456), "val_f1_plan": None, "val_signal_acc": 1.0},
                    "ckpt": "last.ckpt"}  # fmt: skip
    assert [p.name for p in path.parent.iterdir()] == ["metrics.json"]  # no temp file left behind
    with pytest.raises(ValueError, match="scalar"):
        write_metrics_json({"bad": torch.zeros(2)}, path)
    assert json.loads(path.read_text())["metrics"]["val_signal_acc"] == 1.0  # failed write kept the old file


def test_signal_recall_against_torchmetrics():
    from torchmetrics.classification import MulticlassRecall

    reference = MulticlassRecall(num_classes=4, average=None)
    recall = SignalRecall()
    seen = torch.zeros(4, dtype=torch.bool)
    for output, batch in _batches():
        recall.update(output, batch)
        reference.update(output.signal.argmax(1), batch.labels.signal)
        seen[batch.labels.signal] = True
    ours = recall.compute()
    values = torch.stack([ours[f"signal_recall_{n}"] for n in ("none", "green", "yellow", "red")])
    expected = reference.compute().double()
    assert torch.allclose(values[seen], expected[seen]) and values[~seen].isnan().all()
