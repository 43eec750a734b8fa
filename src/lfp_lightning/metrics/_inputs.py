"""Shared input checks of the metrics: every ``update(output, batch)`` needs labels that fit the output."""

from __future__ import annotations

from lfp_lightning.structures import DrivingLabels, LFPBatch, LFPOutput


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
