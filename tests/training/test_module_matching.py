"""One matching per step: LFPModule pairs lanes once and hands the pairing to the loss, the metrics and callbacks."""

from __future__ import annotations

import pytest
import torch
from lightning.pytorch import Callback, Trainer
from torch import nn
from torch.utils.data import DataLoader

import lfp_lightning.training.matching as matching
from lfp_lightning.core.structures import (
    DoubleEdge,
    DoubleEdgeLogits,
    DrivingLabels,
    LFPBatch,
    LFPOutput,
    SensorBatch,
    StepOutput,
)
from lfp_lightning.model import RecordsInitArgs
from lfp_lightning.training.loss import LFPLoss
from lfp_lightning.training.matching import HungarianMatcher, SlotOrderMatcher
from lfp_lightning.training.module import LFPModule
from model_helpers import blank_sensors

# Cost weights under which the Hungarian matching picks the far, confident slot instead of the near one.
CONFIDENCE_FIRST = {"match_point_weight": 0.01, "match_exist_weight": 10.0}


def _frame(far_first: bool = False) -> tuple[LFPOutput, LFPBatch]:
    """One GT lane (edges at y = ±2 m, x = 10 m, one point each) and two predicted slots: a near one 1 m off
    along x with exist logit 0.1 (slot 0) and a far one 20 m off along y with exist logit 3 (slot 1; slot 0
    with ``far_first``). Both exist, so both count in the lane metrics."""
    gt_points = torch.tensor([[[[10.0, 2.0, 0.0]], [[10.0, -2.0, 0.0]]]])
    lanes = DoubleEdge(
        points=gt_points[None],
        occ=torch.zeros(1, 1, 2, 1, dtype=torch.bool),
        plan=torch.ones(1, 1, 2, 1, dtype=torch.bool),
        intersection=torch.tensor([[False]]),
        direction=torch.tensor([[True]]),
        valid=torch.tensor([[True]]),
    )
    labels = DrivingLabels(lanes, torch.tensor([3.0]), torch.tensor([1]), torch.zeros(1, 1, 2, 1, dtype=torch.uint8))
    sensors = blank_sensors()
    near = gt_points + torch.tensor([1.0, 0.0, 0.0])
    far = gt_points + torch.tensor([0.0, 20.0, 0.0])
    order = [1, 0] if far_first else [0, 1]
    points = torch.cat([near, far])[order][None]  # [1, 2, 2, 1, 3]
    pred = DoubleEdgeLogits(
        points=points,
        occ=torch.full((1, 2, 2, 1), -2.0),
        plan=torch.full((1, 2, 2, 1), 2.0),
        intersection=torch.full((1, 2), -2.0),
        direction=torch.full((1, 2), 2.0),
        exist=torch.tensor([[0.1, 3.0]])[:, order],
    )
    output = LFPOutput(pred, points.flatten(2, 3), torch.full((1, 2), 0.5), torch.tensor([3.0]), torch.zeros(1, 4))
    return output, LFPBatch(sensors, labels).validate()


class FixedOutputNet(RecordsInitArgs, nn.Module):
    """Returns ``_frame(far_first)``'s output for every batch."""

    def __init__(self, far_first: bool = False) -> None:
        super().__init__()
        self.far_first = far_first
        self.scale = nn.Parameter(torch.ones(()))

    def forward(self, sensors: SensorBatch) -> LFPOutput:
        return _frame(self.far_first)[0]


class KeepOutputs(Callback):
    def __init__(self) -> None:
        self.outputs: list[object] = []

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        self.outputs.append(outputs)


def _validate(loss: LFPLoss, far_first: bool = False, callbacks: list[Callback] | None = None) -> dict[str, float]:
    module = LFPModule(FixedOutputNet(far_first), loss=loss)  # type: ignore[arg-type]
    trainer = Trainer(
        accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False, callbacks=callbacks
    )
    loader = DataLoader([_frame(far_first)[1]], batch_size=None)
    return {k: float(v) for k, v in trainer.validate(module, loader, verbose=False)[0].items()}


@pytest.mark.parametrize(
    ("weights", "lane_l1", "edge"),
    [({}, 1.0, 1.0), (CONFIDENCE_FIRST, 20.0, 20.0)],
    ids=["default costs: near slot", "confidence first: far slot"],
)
def test_loss_and_metrics_pair_lanes_identically_whatever_the_cost_weights(weights, lane_l1, edge) -> None:
    """The metrics score the loss's pairing. Before the explicit matching the metrics kept the default costs:
    with ``CONFIDENCE_FIRST`` the loss trained the far slot (L_edg 20 m) while lane L1 scored the near one (1 m)."""
    result = _validate(LFPLoss(point_reduction="mean", **weights))
    # mean point L1: near slot |dx| = 1 m at both points; far slot |dy| = 20 m; L_edg averages over x/y/z too
    assert result["val_loss_edge"] == pytest.approx(edge / 3)
    assert result["val_lane_l1"] == pytest.approx(lane_l1)


def test_slot_order_training_is_scored_with_default_hungarian_costs() -> None:
    """Slot order trains the far slot 0 on GT slot 0; the metrics pair by Hungarian matching at the default
    costs (the near slot 1), as for any other model."""
    result = _validate(LFPLoss(point_reduction="mean", matcher=SlotOrderMatcher()), far_first=True)
    assert result["val_loss_edge"] == pytest.approx(20.0 / 3)
    assert result["val_lane_l1"] == pytest.approx(1.0)


def test_validation_step_returns_its_output_batch_and_pairing() -> None:
    keep = KeepOutputs()
    _validate(LFPLoss(**CONFIDENCE_FIRST), callbacks=[keep])
    (step,) = keep.outputs
    assert isinstance(step, StepOutput)
    assert isinstance(step.output, LFPOutput) and isinstance(step.batch, LFPBatch)
    assert (step.match.batch.tolist(), step.match.pred.tolist(), step.match.gt.tolist()) == ([0], [1], [0])


def test_one_hungarian_solve_per_sample_and_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """Loss and metrics of one validation step share one matching: one assignment problem per labelled frame."""
    calls: list[int] = []
    solve = matching.linear_sum_assignment
    monkeypatch.setattr(matching, "linear_sum_assignment", lambda cost: calls.append(1) or solve(cost))
    _validate(LFPLoss(matcher=HungarianMatcher(0.5, 2.0)))
    assert len(calls) == 1
