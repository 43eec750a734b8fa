"""Random and structured ``LFPOutput`` / ``LFPBatch`` pairs for the metric tests, plus plain-Python references."""

from __future__ import annotations

import itertools

import numpy as np
import torch

from lfp_lightning.core.structures import (
    DoubleEdge,
    DoubleEdgeLogits,
    DrivingLabels,
    LFPBatch,
    LFPOutput,
    SensorBatch,
    Signal,
)
from planning_helpers import edges, straight


def sensors(batch: int, target: np.ndarray | None = None) -> SensorBatch:
    """Minimal sensors (the metrics read only the target point)."""
    tp = torch.zeros(batch, 2) if target is None else torch.as_tensor(target, dtype=torch.float32)
    return SensorBatch(
        images=torch.zeros(batch, 1, 3, 2, 2, dtype=torch.uint8),
        intrinsics=torch.eye(3).expand(batch, 1, 3, 3).clone(),
        extrinsics=torch.eye(4).expand(batch, 1, 4, 4).clone(),
        lidar=torch.zeros(batch, 1, 4),
        lidar_counts=torch.zeros(batch, dtype=torch.long),
        target_point=tp,
        ego_speed=torch.zeros(batch),
    )


def make_labels(points, occ_agent, plan, intersection, direction, valid, target_speed, signal) -> DrivingLabels:
    occ_agent = torch.as_tensor(occ_agent, dtype=torch.uint8)
    return DrivingLabels(
        lanes=DoubleEdge(
            points=torch.as_tensor(points, dtype=torch.float32),
            occ=occ_agent > 0,
            plan=torch.as_tensor(plan, dtype=torch.bool),
            intersection=torch.as_tensor(intersection, dtype=torch.bool),
            direction=torch.as_tensor(direction, dtype=torch.bool),
            valid=torch.as_tensor(valid, dtype=torch.bool),
        ),
        target_speed=torch.as_tensor(target_speed, dtype=torch.float32),
        signal=torch.as_tensor(signal, dtype=torch.long),
        occ_agent=occ_agent,
    )


def make_output(points, occ, plan, intersection, direction, exist, speed, signal_logits) -> LFPOutput:
    lanes = DoubleEdgeLogits(*(torch.as_tensor(a, dtype=torch.float32) for a in
                               (points, occ, plan, intersection, direction, exist)))  # fmt: skip
    b, n, _, p, _ = lanes.points.shape
    return LFPOutput(
        lanes=lanes,
        lane_prior=lanes.points.reshape(b, n, 2 * p, 3).clone(),
        lane_weight=torch.full((b, n), 0.5),
        speed=torch.as_tensor(speed, dtype=torch.float32),
        signal=torch.as_tensor(signal_logits, dtype=torch.float32),
    )


def random_pair(seed: int, batch: int = 3, n_pred: int = 4, n_gt: int = 3, p: int = 5) -> tuple[LFPOutput, LFPBatch]:
    """Random GT lanes (0..n_gt valid per frame, junk in invalid slots) and predictions near a permutation of them."""
    rng = np.random.default_rng(seed)
    gt_points = rng.uniform([-20, -30, -2], [60, 30, 2], size=(batch, n_gt, 2, p, 3))
    valid = np.zeros((batch, n_gt), bool)
    for b in range(batch):
        valid[b, rng.permutation(n_gt)[: rng.integers(0, n_gt + 1)]] = True
    occ_agent = rng.integers(0, 3, size=(batch, n_gt, 2, p))
    labels = make_labels(
        gt_points, occ_agent, rng.random((batch, n_gt, 2, p)) < 0.4, rng.random((batch, n_gt)) < 0.4,
        rng.random((batch, n_gt)) < 0.6, valid, rng.uniform(0, 10, batch), rng.integers(0, 4, batch),
    )  # fmt: skip
    pred_points = rng.uniform([-20, -30, -2], [60, 30, 2], size=(batch, n_pred, 2, p, 3))
    for b in range(batch):
        m = min(n_pred, n_gt)
        slots = rng.permutation(n_pred)[:m]
        pred_points[b, slots] = gt_points[b, :m] + rng.normal(0, 1.0, size=gt_points[b, :m].shape)
    output = make_output(
        pred_points, rng.normal(size=(batch, n_pred, 2, p)), rng.normal(size=(batch, n_pred, 2, p)),
        rng.normal(size=(batch, n_pred)), rng.normal(size=(batch, n_pred)), rng.normal(0.5, 1.5, (batch, n_pred)),
        rng.uniform(0, 10, batch), rng.normal(size=(batch, len(Signal))),
    )  # fmt: skip
    return output, LFPBatch(sensors(batch), labels)


def road_pair(seed: int, batch: int = 4, n_lanes: int = 4, p: int = 10) -> tuple[LFPOutput, LFPBatch]:
    """Structured frames for the driving proxy: parallel curved lanes, a GT route on the ego lane (sometimes with a
    lane change), agents on some stations, and a noisy prediction of it all."""
    rng = np.random.default_rng(seed)
    gt = np.zeros((batch, n_lanes, 2, p, 3))
    plan = np.zeros((batch, n_lanes, 2, p), bool)
    valid = np.zeros((batch, n_lanes), bool)
    direction = np.zeros((batch, n_lanes), bool)
    occ_agent = np.zeros((batch, n_lanes, 2, p), np.uint8)
    targets = np.zeros((batch, 2))
    for b in range(batch):
        n_valid = int(rng.integers(1, n_lanes + 1))
        curvature = rng.uniform(-0.004, 0.004)
        for lane in range(n_valid):
            centre = straight(-10, 50, 3.5 * lane - 1.75 * (n_valid > 2))
            centre[:, 1] += curvature * centre[:, 0] ** 2
            gt[b, lane] = edges(centre, p)
            direction[b, lane] = lane == 0 or rng.random() < 0.5
        valid[b, :n_valid] = True
        change = n_valid > 1 and direction[b, 1] and rng.random() < 0.5
        switch = int(rng.integers(3, p - 3))
        plan[b, 0, :, : switch + 1 if change else p] = True
        if change:
            plan[b, 1, :, switch + 1 :] = True
        end_lane = 1 if change else 0
        targets[b] = 0.5 * (gt[b, end_lane, 0, -1, :2] + gt[b, end_lane, 1, -1, :2])
        first_ahead = int(np.argmax(gt[b, 0, 0, :, 0] > 0))
        for _ in range(int(rng.integers(0, 4))):
            lane, station = int(rng.integers(0, n_valid)), int(rng.integers(0, p))
            if rng.random() < 0.5:  # often right ahead of the ego, where a moving prediction hits it
                lane, station = 0, first_ahead
            occ_agent[b, lane, :, station] = rng.integers(1, 3)
    labels = make_labels(
        gt, occ_agent, plan, rng.random((batch, n_lanes)) < 0.3, direction, valid,
        rng.choice([0.0, 8.0], batch), rng.integers(0, 4, batch),
    )  # fmt: skip
    pred = gt + rng.normal(0, 0.3, gt.shape) + rng.normal(0, 1.0, (batch, n_lanes, 1, 1, 3)) * [1, 1, 0]
    flip = rng.random(plan.shape) < 0.1
    exist = np.where(valid & (rng.random(valid.shape) < 0.9), 3.0, -3.0)
    output = make_output(
        pred, np.where(occ_agent > 0, 2.0, -2.0), np.where(plan ^ flip, 2.0, -2.0), rng.normal(size=valid.shape),
        np.where(direction, 2.0, -2.0), exist, rng.choice([0.0, 3.0, 8.0], batch), rng.normal(size=(batch, 4)),
    )  # fmt: skip
    return output, LFPBatch(sensors(batch, targets), labels)


def reference_matching(pred_points, gt_points, gt_valid, pred_exist):
    """Brute-force optimal pairing per frame: list of (b, pred_slot, gt_slot), cost as in the shared matching."""
    pairs = []
    for b in range(pred_points.shape[0]):
        gt_slots = [j for j in range(gt_points.shape[1]) if gt_valid[b, j]]
        n_pred = pred_points.shape[1]
        cost = np.zeros((n_pred, len(gt_slots)))
        for i in range(n_pred):
            for k, j in enumerate(gt_slots):
                cost[i, k] = np.abs(pred_points[b, i] - gt_points[b, j]).mean() - 1 / (1 + np.exp(-pred_exist[b, i]))
        best, best_cost = None, np.inf
        m = min(n_pred, len(gt_slots))
        for gts in itertools.combinations(range(len(gt_slots)), m):
            for preds in itertools.permutations(range(n_pred), m):
                total = sum(cost[i, k] for i, k in zip(preds, gts, strict=True))
                if total < best_cost - 1e-12:
                    best, best_cost = list(zip(preds, gts, strict=True)), total
        pairs += [(b, i, gt_slots[k]) for i, k in (best or [])]
    return pairs


def to_numpy(output: LFPOutput, batch: LFPBatch) -> dict[str, np.ndarray]:
    labels = batch.labels
    assert labels is not None
    return {
        "pred_points": output.lanes.points.double().numpy(),
        "gt_points": labels.lanes.points.double().numpy(),
        "gt_valid": labels.lanes.valid.numpy(),
        "exist": output.lanes.exist.double().numpy(),
    }
