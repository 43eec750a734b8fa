"""Offline metrics of lfp-lightning (docs/metrics.md): ``torchmetrics`` ``Metric``s with sum states (DDP-safe).

Every metric is updated with ``update(output: LFPOutput, batch: LFPBatch)``;
the lane metrics (``LanePointL1``, ``AttributeF1``) also take the step's
pairing, ``update(..., match=LaneMatch)`` (``MetricCollection.update`` hands
a ``match`` keyword only to the metrics that take one).
``default_metrics()`` bundles them in one ``MetricCollection`` whose
``compute()`` returns a flat dict of scalars; clone it per split with
``default_metrics().clone(prefix="val_")``.
"""

from __future__ import annotations

from torchmetrics import MetricCollection

from lfp_lightning.metrics.attribute_f1 import AttributeF1
from lfp_lightning.metrics.driving_proxy import DrivingScoreProxy, FrameDrivingScore
from lfp_lightning.metrics.lane_point_l1 import LanePointL1
from lfp_lightning.metrics.plan_lateral import PlanLateralError
from lfp_lightning.metrics.report import format_metric_table, report_metrics, write_metrics_json
from lfp_lightning.metrics.speed_signal import SignalAccuracy, SignalRecall, SpeedError
from lfp_lightning.planning.interpreter import DoubleEdgeInterpreter

__all__ = [
    "AttributeF1",
    "DrivingScoreProxy",
    "FrameDrivingScore",
    "LanePointL1",
    "PlanLateralError",
    "SignalAccuracy",
    "SignalRecall",
    "SpeedError",
    "default_metrics",
    "format_metric_table",
    "report_metrics",
    "write_metrics_json",
]


def default_metrics(
    near_distance: float = 20.0,
    interpreter: DoubleEdgeInterpreter | None = None,
    prefix: str | None = None,
) -> MetricCollection:
    """All offline metrics in one collection (``compute_groups=False``: the metrics share no states).

    ``compute()`` keys (each with ``prefix`` in front): ``lane_l1``,
    ``lane_l1_x/y/z``, ``lane_l1_near``, ``lane_l1_far`` (m);
    ``f1_intersection``, ``f1_direction``, ``f1_occupancy``, ``f1_plan``,
    ``f1_existence``; ``RC_proxy``, ``IS_proxy``, ``DS_proxy``,
    ``rate_collision_vehicle``, ``rate_collision_pedestrian``,
    ``rate_red_light``, ``rate_off_lane``, ``off_lane_share``;
    ``plan_lat_5m/10m/20m`` (m), ``plan_missing``; ``speed_mae`` (m/s);
    ``signal_acc``; ``signal_recall_none/green/yellow/red``.
    """
    return MetricCollection(
        {
            "lane_l1": LanePointL1(near_distance=near_distance),
            "attribute_f1": AttributeF1(),
            "driving": DrivingScoreProxy(interpreter=interpreter),
            "plan_lateral": PlanLateralError(interpreter=interpreter),
            "speed_mae": SpeedError(),
            "signal_acc": SignalAccuracy(),
            "signal_recall": SignalRecall(),
        },
        prefix=prefix,
        compute_groups=False,
    )
