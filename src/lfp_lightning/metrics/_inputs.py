"""Shared input checks of the metrics: every ``update(output, batch)`` needs labels that fit the output."""

from __future__ import annotations

from collections.abc import Iterator

from torch import Tensor

from lfp_lightning.core.structures import DrivingLabels, LFPBatch, LFPOutput
from lfp_lightning.planning.interpreter import DoubleEdgeInterpreter


def labels_for(output: LFPOutput, batch: LFPBatch, owner: str) -> DrivingLabels:
    """The batch's labels, after checking they line up with ``output`` (batch size and points per edge)."""
    if batch.labels is None:
        raise ValueError(f"{owner}.update: batch.labels is None; metrics need a labelled batch")
    labels = batch.labels
    if output.batch_size != labels.batch_size:
        raise ValueError(f"{owner}.update: output has batch size {output.batch_size}, labels have {labels.batch_size}")
    pred_shape, gt_shape = tuple(output.lanes.points.shape), tuple(labels.lanes.points.shape)
    if pred_shape[2:] != gt_shape[2:]:
        raise ValueError(
            f"{owner}.update: predicted lane points {list(pred_shape)} and labels {list(gt_shape)} "
            "must share [2, P, 3] (P points per edge)"
        )
    return labels


def interpreted_paths(
    interpreter: DoubleEdgeInterpreter, output: LFPOutput, labels: DrivingLabels, batch: LFPBatch
) -> Iterator[tuple[int, Tensor, Tensor]]:
    """``(sample, GT path, predicted path)`` for every sample with a non-empty GT path (both ``[K, 3]`` metres).

    GT: ``valid`` lanes and GT plan flags; prediction: ``exist`` and ``plan`` logits > 0; both towards the
    sample's target point, through the same interpreter.
    """
    pred, gt = output.lanes, labels.lanes
    target = batch.sensors.target_point
    for b in range(output.batch_size):
        gt_path, _ = interpreter.plan_path(gt.points[b], gt.plan[b], gt.valid[b], target_point=target[b])
        if gt_path.shape[0] == 0:
            continue
        pred_path, _ = interpreter.plan_path(
            pred.points[b], pred.plan[b] > 0, pred.exist[b] > 0, target_point=target[b]
        )
        yield b, gt_path, pred_path
