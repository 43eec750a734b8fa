"""LFPLoss terms against values worked out by hand on a one-lane example."""

from __future__ import annotations

import math

import pytest
import torch

from lfp_lightning.core.structures import DoubleEdge, DoubleEdgeLogits, DrivingLabels, LFPBatch, LFPOutput, SensorBatch
from lfp_lightning.training.loss import LFPLoss
from model_helpers import blank_sensors


def _sigmoid(x: float) -> float:
    return 1 / (1 + math.exp(-x))


def _bce(x: float, t: int) -> float:
    p = _sigmoid(x)
    return -math.log(p) if t else -math.log(1 - p)


def _focal(x: float, t: int, alpha: float = 0.25, gamma: float = 2.0) -> float:
    p = _sigmoid(x)
    p_t = p if t else 1 - p
    return (alpha if t else 1 - alpha) * (1 - p_t) ** gamma * _bce(x, t)


def _example(learned: bool = True) -> tuple[LFPOutput, LFPBatch]:
    """B=1, N_d=2 predicted slots, P=1 point per edge, one valid ground-truth lane (slot 0 of 2)."""
    gt_points = torch.tensor([[[[10.0, 2.0, 0.0]], [[10.0, -2.0, 0.0]]], [[[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]]]])
    lanes = DoubleEdge(
        points=gt_points[None],
        occ=torch.tensor([[[[True], [False]], [[False], [False]]]]),
        plan=torch.tensor([[[[True], [False]], [[False], [False]]]]),
        intersection=torch.tensor([[True, False]]),
        direction=torch.tensor([[False, False]]),
        valid=torch.tensor([[True, False]]),
    )
    labels = DrivingLabels(
        lanes=lanes,
        target_speed=torch.tensor([3.5]),
        signal=torch.tensor([1]),
        occ_agent=lanes.occ.to(torch.uint8),
    )
    sensors = blank_sensors()
    # predicted slot 1 is the one near the ground truth; slot 0 is far away
    points = torch.tensor([[[[40.0, 20.0, 0.0]], [[40.0, 16.0, 0.0]]], [[[11.0, 2.0, 0.0]], [[10.0, -1.0, 0.5]]]])
    prior = torch.tensor([[[35.0, 20.0, 0.0], [35.0, 16.0, 0.0]], [[12.0, 2.0, 0.0], [10.0, -2.0, 1.0]]])
    pred = DoubleEdgeLogits(
        points=points[None],
        occ=torch.tensor([[[[0.1], [0.2]], [[2.0], [-1.0]]]]),
        plan=torch.tensor([[[[0.4], [0.1]], [[0.3], [-0.2]]]]),
        intersection=torch.tensor([[-3.0, 1.0]]),
        direction=torch.tensor([[2.0, 0.5]]),
        exist=torch.tensor([[-0.4, 0.7]]),
    )
    output = LFPOutput(
        lanes=pred,
        lane_prior=prior[None],
        lane_weight=torch.tensor([[0.9, 0.5]]),
        speed=torch.tensor([3.0]),
        signal=torch.tensor([[1.0, 2.0, 0.0, 0.0]]),
        lane_prior_learned=torch.tensor([learned]),
    )
    return output, LFPBatch(sensors, labels).validate()


def test_each_term_matches_hand_computed_value() -> None:
    output, batch = _example()
    terms = LFPLoss()(output, batch)
    assert terms.num_matched == 1
    assert float(terms.edge) == pytest.approx(1.0 + 1.0 + 0.5)  # |11-10| + |-1+2| + |0.5-0|
    assert float(terms.roi) == pytest.approx(2.0 + 1.0)  # |12-10| + |1-0|
    assert float(terms.intersection) == pytest.approx(_focal(1.0, 1))
    assert float(terms.direction) == pytest.approx(_focal(0.5, 0))
    assert float(terms.occupancy) == pytest.approx(_focal(2.0, 1) + _focal(-1.0, 0))
    d = math.hypot(10.0, 2.0)  # both edge points are sqrt(10^2 + 2^2) m from the target point (20, 0)

    def plan_term(x: float, t: int) -> float:
        ce = _bce(x, t)
        return (0.25 * (1 - math.exp(-ce))) ** 2 * ce / d

    assert float(terms.plan) == pytest.approx(plan_term(0.3, 1) + plan_term(-0.2, 0))
    assert float(terms.exist) == pytest.approx(_focal(0.7, 1) + _focal(-0.4, 0))
    accuracy = math.exp(-3.0 / 6 / 1.0)  # mean |R_lane - gt| = 3 m / 6 coordinates, tau = 1 m
    assert float(terms.lane_weight) == pytest.approx(-(accuracy * math.log(0.5) + (1 - accuracy) * math.log(0.5)))
    assert float(terms.speed) == pytest.approx(0.5 * 0.5**2)  # SmoothL1, |3 - 3.5| < 1
    assert float(terms.signal) == pytest.approx(math.log(math.e + math.e**2 + 2) - 2.0)
    weights = {"roi": 3, "intersection": 2, "direction": 1, "occupancy": 3, "plan": 4, "edge": 5, "speed": 1}
    weights.update({"signal": 0.1, "exist": 1, "lane_weight": 1})
    expected_total = sum(w * float(getattr(terms, name)) for name, w in weights.items())
    assert float(terms.total) == pytest.approx(expected_total)


def test_plan_distance_is_clamped_at_one_metre() -> None:
    loss = LFPLoss()
    logits, targets = torch.tensor([[[0.3]]]), torch.tensor([[[True]]])
    points = torch.tensor([[[[20.2, 0.1, 0.0]]]])
    value = loss.plan_loss(logits, targets, points, torch.tensor([[20.0, 0.0]]))
    ce = _bce(0.3, 1)
    assert float(value) == pytest.approx((0.25 * (1 - math.exp(-ce))) ** 2 * ce / 1.0)


def test_mean_point_reduction() -> None:
    output, batch = _example()
    terms = LFPLoss(point_reduction="mean")(output, batch)
    assert float(terms.edge) == pytest.approx(2.5 / 6)
    assert float(terms.roi) == pytest.approx(3.0 / 6)


def test_unlearned_prior_is_not_supervised() -> None:
    output, batch = _example(learned=False)
    output.lane_prior.requires_grad_()
    output.lane_weight.requires_grad_()
    terms = LFPLoss()(output, batch)
    assert float(terms.roi.detach()) == 0.0 and float(terms.lane_weight.detach()) == 0.0
    assert float(terms.edge) == pytest.approx(2.5)
    terms.total.backward()
    assert output.lane_prior.grad is not None and not output.lane_prior.grad.any()
    assert output.lane_weight.grad is not None and not output.lane_weight.grad.any()


def test_no_valid_lanes_gives_zero_lane_terms() -> None:
    output, batch = _example()
    assert batch.labels is not None
    batch.labels.lanes.valid[:] = False
    terms = LFPLoss()(output, batch)
    assert terms.num_matched == 0
    for name in ("roi", "edge", "intersection", "direction", "occupancy", "plan", "lane_weight"):
        assert float(getattr(terms, name)) == 0.0
    assert float(terms.exist) == pytest.approx(_focal(0.7, 0) + _focal(-0.4, 0))
    assert torch.isfinite(terms.total)


def test_loss_needs_labels() -> None:
    output, batch = _example()
    with pytest.raises(ValueError, match=r"batch\.labels"):
        LFPLoss()(output, LFPBatch(batch.sensors, None))


def _random_example(seed: int) -> tuple[LFPOutput, LFPBatch]:
    g = torch.Generator().manual_seed(seed)
    b, n_d, m, p = 2, 5, 4, 3

    def rand(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=g)

    occ = rand(b, m, 2, p) > 0.5
    valid = torch.tensor([[True, True, False, True], [True, False, False, False]])
    labels = DrivingLabels(
        lanes=DoubleEdge(rand(b, m, 2, p, 3) * 10, occ, rand(b, m, 2, p) > 0, rand(b, m) > 0, rand(b, m) > 0, valid),
        target_speed=rand(b).abs(),
        signal=torch.tensor([0, 3]),
        occ_agent=occ.to(torch.uint8),
    )
    sensors = SensorBatch(
        images=torch.zeros(b, 1, 3, 2, 2, dtype=torch.uint8),
        intrinsics=torch.eye(3).expand(b, 1, 3, 3),
        extrinsics=torch.eye(4).expand(b, 1, 4, 4),
        lidar=torch.zeros(b, 1, 4),
        lidar_counts=torch.zeros(b, dtype=torch.long),
        target_point=rand(b, 2) * 10,
        ego_speed=rand(b).abs(),
    )
    lanes = DoubleEdgeLogits(rand(b, n_d, 2, p, 3) * 10, rand(b, n_d, 2, p), rand(b, n_d, 2, p), *rand(3, b, n_d))
    output = LFPOutput(lanes, rand(b, n_d, 2 * p, 3) * 10, torch.rand(b, n_d, generator=g), rand(b), rand(b, 4))
    return output, LFPBatch(sensors, labels).validate()


def _permute_predictions(output: LFPOutput, order: torch.Tensor) -> LFPOutput:
    lanes = output.lanes
    permuted = DoubleEdgeLogits(
        *(getattr(lanes, f)[:, order] for f in ("points", "occ", "plan", "intersection", "direction", "exist"))
    )
    return LFPOutput(permuted, output.lane_prior[:, order], output.lane_weight[:, order], output.speed, output.signal)


def test_loss_is_invariant_to_slot_permutations() -> None:
    output, batch = _random_example(0)
    assert batch.labels is not None
    loss = LFPLoss()
    reference = loss(output, batch).as_dict()
    pred_order = torch.tensor([3, 0, 4, 1, 2])
    shuffled = loss(_permute_predictions(output, pred_order), batch).as_dict()
    gt = batch.labels.lanes
    gt_order = torch.tensor([2, 3, 0, 1])
    fields = ("points", "occ", "plan", "intersection", "direction", "valid")
    permuted_gt = DoubleEdge(*(getattr(gt, f)[:, gt_order] for f in fields))
    labels = DrivingLabels(
        permuted_gt, batch.labels.target_speed, batch.labels.signal, batch.labels.occ_agent[:, gt_order]
    )
    gt_shuffled = loss(output, LFPBatch(batch.sensors, labels)).as_dict()
    for name, value in reference.items():
        assert float(shuffled[name]) == pytest.approx(float(value), rel=1e-5), name
        assert float(gt_shuffled[name]) == pytest.approx(float(value), rel=1e-5), name


def test_the_loss_trains_with_the_pairing_it_is_given() -> None:
    """``LFPLoss(output, batch, match)`` uses ``match``; without it the loss runs its own matcher."""
    from lfp_lightning.training.matching import LaneMatch

    output, batch = _example()
    loss = LFPLoss()
    own = loss.match(output, batch)
    assert (own.batch.tolist(), own.pred.tolist(), own.gt.tolist()) == ([0], [1], [0])
    assert float(loss(output, batch, own).total) == float(loss(output, batch).total)
    far = LaneMatch(torch.tensor([0]), torch.tensor([0]), torch.tensor([0]))  # the far slot 0 instead
    # L_edg of slot 0: |40-10| + |20-2| + |40-10| + |16+2| = 96 (sum over both edges' single points)
    assert float(loss(output, batch, far).edge) == pytest.approx(96.0)


def test_ego_distance_plan_weight_weighs_near_stations_most() -> None:
    from lfp_lightning.training.loss import EgoDistanceWeight, TargetDistanceWeight

    points = torch.tensor([[[[5.0, 0.0, 0.0], [20.0, 0.0, 0.0], [40.0, 3.0, 0.0]]] * 2])  # [1, 2, 3, 3]
    target = torch.tensor([[40.0, 0.0]])
    near_first = EgoDistanceWeight(10.0)(points, target)[0, 0]
    paper = TargetDistanceWeight(1.0)(points, target)[0, 0]
    assert near_first.tolist() == pytest.approx([1.0, 0.5, 10.0 / math.hypot(40.0, 3.0)])
    assert paper.tolist() == pytest.approx([1 / 35.0, 1 / 20.0, 1 / 3.0])  # the paper's: nearest weighs least
    output, batch = _example()
    ce = _bce(0.3, 1), _bce(-0.2, 0)
    value = float(LFPLoss(plan_weight=EgoDistanceWeight(5.0))(output, batch).plan)
    weight = 5.0 / math.hypot(10.0, 2.0)  # both GT edge points are 10.2 m from the ego
    assert value == pytest.approx(sum((0.25 * (1 - math.exp(-c))) ** 2 * c * weight for c in ce))
    with pytest.raises(ValueError, match="near_m"):
        EgoDistanceWeight(0.0)


def test_occupancy_alpha_and_signal_class_weights() -> None:
    output, batch = _example()
    terms = LFPLoss(occupancy_alpha=0.9, signal_class_weights=(0.5, 2.0, 7.0, 1.0))(output, batch)
    assert float(terms.occupancy) == pytest.approx(_focal(2.0, 1, alpha=0.9) + _focal(-1.0, 0, alpha=0.9))
    # one sample of class 1: a weighted mean over one sample is the plain cross-entropy
    assert float(terms.signal) == pytest.approx(math.log(math.e + math.e**2 + 2) - 2.0)
    for bad in ((1.0, 1.0, 1.0), (1.0, -1.0, 1.0, 1.0), (1.0, float("nan"), 1.0, 1.0)):
        with pytest.raises(ValueError, match="signal_class_weights"):
            LFPLoss(signal_class_weights=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="occupancy_alpha"):
        LFPLoss(occupancy_alpha=1.5)


def test_gradient_shares_sum_to_one_and_match_autograd() -> None:
    from lfp_lightning.training.loss import gradient_shares

    output, batch = _example()
    leaves = [output.lanes.points, output.lanes.plan, output.speed]
    for leaf in leaves:
        leaf.requires_grad_(True)
    output.signal.requires_grad_(True)  # a term with a graph that reaches none of the leaves
    loss = LFPLoss()
    terms = loss(output, batch)
    shares = gradient_shares(loss, terms, leaves)
    assert sum(share for _, share in shares.values()) == pytest.approx(1.0)
    assert shares["signal"][0] == 0.0  # the signal logits are not among the leaves
    (speed_grad,) = torch.autograd.grad(loss.weights["speed"] * terms.speed, [output.speed], retain_graph=True)
    assert shares["speed"][0] == pytest.approx(float(speed_grad.norm()))
    terms.total.backward()  # the graph is kept for the caller
