"""Ablation variants A-D (paper Table V): components, gradients, and the YAML composition."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from lightning.pytorch import LightningDataModule

from lfp_lightning.lightning_cli import LFPLightningCLI
from lfp_lightning.loss import LFPLoss
from lfp_lightning.model import (
    CameraOnlyFusion,
    CLMLanePrior,
    EqualFusion,
    ImageBranch,
    LFPFusion,
    LFPHeads,
    LFPNet,
    LidarBranch,
    PillarVFE,
    RandomLanePrior,
)
from lfp_lightning.module import LFPModule
from lfp_lightning.structures import SensorBatch
from lfp_lightning.variants import build, resolve_config
from model_helpers import MICRO, labelled_batch, sensor_batch

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize("variant", ["A", "B", "C", "D"])
def test_every_trainable_parameter_gets_a_gradient(variant: str) -> None:
    torch.manual_seed(0)
    net = build(variant, MICRO)
    batch = labelled_batch(MICRO)
    LFPLoss()(net(batch.sensors), batch).total.backward()
    missing = [n for n, p in net.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.any())]
    assert missing == []
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)


class LidarGuard(SensorBatch):
    """A SensorBatch whose LiDAR fields raise when read."""

    def __getattribute__(self, name: str):  # type: ignore[no-untyped-def]
        if name in ("lidar", "lidar_counts", "lidar_mask"):
            raise AssertionError(f"variant C read SensorBatch.{name}")
        return super().__getattribute__(name)


def test_variant_c_builds_no_lidar_and_never_reads_it() -> None:
    torch.manual_seed(0)
    net = build("C", MICRO)
    assert net.lidar_branch is None
    assert not any(isinstance(m, (LidarBranch, PillarVFE)) for m in net.modules())
    assert not any("lidar" in name or "pillar" in name for name, _ in net.named_parameters())
    assert isinstance(net.fusion, CameraOnlyFusion)
    plain = sensor_batch(MICRO)
    guarded = LidarGuard(**{k: getattr(plain, k) for k in plain.__dataclass_fields__})
    with pytest.raises(AssertionError, match=r"read SensorBatch\.lidar"):
        _ = guarded.lidar
    out = net.eval()(guarded)
    assert out.lanes.points.shape[0] == 2
    assert not any(key.startswith("lidar") for key in out.aux)


def test_variant_b_alpha_one_beta_half() -> None:
    torch.manual_seed(0)
    net = build("B", MICRO).eval()
    assert isinstance(net.fusion, EqualFusion)
    with torch.no_grad():
        out = net(sensor_batch(MICRO))
    assert (out.aux["fusion_alpha"] == 1).all() and (out.aux["fusion_beta"] == 0.5).all()
    q_image, q_lidar = torch.randn(2, 16, 8), torch.randn(2, 16, 8)
    weight = torch.rand(2, 4)
    assert torch.equal(net.fusion.integrate_queries(q_image, q_lidar, weight), q_lidar)
    f = net.fusion.enhance_features(q_image, q_lidar, weight)
    assert torch.allclose(f, 0.5 * q_image + 0.5 * q_lidar)


def test_variant_d_weights_follow_lane_weight() -> None:
    torch.manual_seed(0)
    net = build("D", MICRO).eval()
    assert isinstance(net.fusion, LFPFusion)
    with torch.no_grad():
        out = net(sensor_batch(MICRO))
    assert torch.allclose(out.aux["fusion_alpha"], 1 - out.lane_weight)
    assert torch.allclose(out.aux["fusion_beta"], out.lane_weight)
    # per lane: every point token of lane i gets lane i's weight
    q_image, q_lidar = torch.zeros(1, 8, 1), torch.ones(1, 8, 1)
    weight = torch.tensor([[0.25, 0.75]])
    q = net.fusion.integrate_queries(q_image, q_lidar, weight)
    assert q.flatten().tolist() == [0.75] * 4 + [0.25] * 4
    f = net.fusion.enhance_features(q_image, q_lidar, weight)
    assert f.flatten().tolist() == [0.75] * 4 + [0.25] * 4


def test_variant_a_priors_do_not_depend_on_images() -> None:
    torch.manual_seed(0)
    net_1, net_2 = build("A", MICRO, prior_seed=7).eval(), build("A", MICRO, prior_seed=7).eval()
    assert isinstance(net_1.image_branch.lane_prior, RandomLanePrior)
    assert not any(isinstance(m, CLMLanePrior) for m in net_1.modules())
    first, second = sensor_batch(MICRO, seed=0), sensor_batch(MICRO, seed=1)
    assert not torch.equal(first.images, second.images)
    with torch.no_grad():
        out_1, out_2 = net_1(first), net_2(second)
    assert torch.equal(out_1.lane_prior, out_2.lane_prior)
    assert torch.equal(out_1.lane_weight, out_2.lane_weight)
    assert not out_1.aux["lane_prior_learned"].any()
    prior = out_1.lane_prior
    assert (prior[..., 0] >= -20).all() and (prior[..., 0] <= 60).all()
    assert (prior[..., 1] >= -30).all() and (prior[..., 1] <= 30).all()
    assert (prior[..., 2] >= -4).all() and (prior[..., 2] <= 4).all()
    assert float(prior[..., 0].std()) > 15  # spread over the range, not collapsed
    maps = torch.randn(2, MICRO.num_views, MICRO.embed_dim, 2, 4, requires_grad=True)
    points, weight = RandomLanePrior()(maps, 4, 8)
    assert not points.requires_grad and not weight.requires_grad
    assert list(RandomLanePrior().parameters()) == []


def test_net_rejects_inconsistent_components() -> None:
    image = ImageBranch(embed_dim=32, num_views=2, num_lanes=4, points_per_lane=8, num_heads=2)
    heads = LFPHeads(32, 4, 8)
    with pytest.raises(ValueError, match="needs a lidar_branch"):
        LFPNet(image, None, LFPFusion(), heads)
    with pytest.raises(ValueError, match="camera-only"):
        LFPNet(image, LidarBranch(embed_dim=32, num_heads=2), CameraOnlyFusion(), heads)
    with pytest.raises(ValueError, match="num_lanes"):
        LFPNet(image, None, CameraOnlyFusion(), LFPHeads(32, 5, 8))


def test_build_rejects_unknown_variant_and_fields() -> None:
    with pytest.raises(ValueError, match="variant"):
        build("E")
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        resolve_config({"embed_dims": 3})
    with pytest.raises(ValueError, match="expected one of"):
        resolve_config("huge")


@pytest.mark.parametrize(
    ("variant", "prior", "lidar", "fusion"),
    [
        ("A", RandomLanePrior, LidarBranch, LFPFusion),
        ("B", CLMLanePrior, LidarBranch, EqualFusion),
        ("C", CLMLanePrior, type(None), CameraOnlyFusion),
        ("D", CLMLanePrior, LidarBranch, LFPFusion),
    ],
)
def test_variant_yaml_composes_with_tiny(
    variant: str, prior: type, lidar: type, fusion: type, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sys, "argv", ["lfp"])
    args = ["--config", str(CONFIGS / "tiny.yaml"), "--config", str(CONFIGS / "variants" / f"{variant}.yaml")]
    cli = LFPLightningCLI(LFPModule, LightningDataModule, subclass_mode_data=True, args=args, run=False)
    net = cli.model.net
    assert isinstance(net.image_branch.lane_prior, prior)
    assert isinstance(net.lidar_branch, lidar)
    assert isinstance(net.fusion, fusion)
    reference = {n: p.shape for n, p in build(variant, "tiny").named_parameters()}
    assert {n: p.shape for n, p in net.named_parameters()} == reference


def test_paper_yaml_matches_paper_preset(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "argv", ["lfp"])
    args = ["--config", str(CONFIGS / "paper.yaml"), "--trainer.accelerator=cpu"]
    cli = LFPLightningCLI(LFPModule, LightningDataModule, subclass_mode_data=True, args=args, run=False)
    shapes = {n: p.shape for n, p in cli.model.net.named_parameters()}
    reference = {n: p.shape for n, p in build("D", "paper").named_parameters()}
    assert shapes == reference
