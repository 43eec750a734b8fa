"""Ablation variants A-D (paper Table V): components, gradients, and the YAML composition."""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from lightning.pytorch import LightningDataModule

from lfp_lightning.cli.lightning_cli import LFPLightningCLI
from lfp_lightning.core.structures import SensorBatch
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
    TargetPointCondition,
    TargetSpeedCondition,
)
from lfp_lightning.training.loss import LFPLoss
from lfp_lightning.training.module import LFPModule
from lfp_lightning.variants import (
    VARIANTS,
    ModelConfig,
    Variant,
    VariantRegistry,
    build,
    equal_fusion,
    register,
    resolve_config,
    unregister,
)
from model_helpers import MICRO, labelled_batch, sensor_batch
from paths import CONFIGS, ROOT
from sweeps import ablations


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
    assert out.lidar is None


def test_variant_b_alpha_one_beta_half() -> None:
    torch.manual_seed(0)
    net = build("B", MICRO).eval()
    assert isinstance(net.fusion, EqualFusion)
    with torch.no_grad():
        out = net(sensor_batch(MICRO))
    assert (out.aux["fusion_alpha"] == 1).all() and (out.aux["fusion_beta"] == 0.5).all()
    q_image, q_lidar = torch.randn(2, 16, 8), torch.randn(2, 16, 8)
    alpha, beta = net.fusion.weights(torch.rand(2, 4))
    assert torch.equal(net.fusion.integrate_queries(q_image, q_lidar, alpha), q_lidar)
    f = net.fusion.enhance_features(q_image, q_lidar, beta)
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
    alpha, beta = net.fusion.weights(torch.tensor([[0.25, 0.75]]))
    q = net.fusion.integrate_queries(q_image, q_lidar, alpha)
    assert q.flatten().tolist() == [0.75] * 4 + [0.25] * 4
    f = net.fusion.enhance_features(q_image, q_lidar, beta)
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
    assert out_1.lane_prior_learned is not None and not out_1.lane_prior_learned.any()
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


def _assembled_by_hand(variant: str, c: ModelConfig, prior_seed: int) -> LFPNet:
    """Variant ``variant`` put together from the model's classes, parts made in the order the registry makes them
    (lane prior, condition, image branch, LiDAR branch, fusion, heads)."""
    if variant == "A":
        prior: torch.nn.Module = RandomLanePrior(seed=prior_seed)
    else:
        prior = CLMLanePrior(c.embed_dim, c.num_views, c.num_lanes, c.points_per_lane, pool_size=c.prior_pool_size)
    condition = (TargetSpeedCondition if c.ego_speed_input else TargetPointCondition)(c.embed_dim)
    image = ImageBranch(
        backbone=c.backbone,
        backbone_weights=c.backbone_weights,
        backbone_stages=c.backbone_stages,
        num_views=c.num_views,
        embed_dim=c.embed_dim,
        num_lanes=c.num_lanes,
        points_per_lane=c.points_per_lane,
        num_layers=c.num_layers,
        num_heads=c.num_heads,
        dropout=c.dropout,
        lane_prior=prior,
        condition=condition,
    )
    lidar = None
    if variant != "C":
        lidar = LidarBranch(
            embed_dim=c.embed_dim,
            num_layers=c.num_layers,
            num_heads=c.num_heads,
            dropout=c.dropout,
            pillar_channels=c.pillar_channels,
            max_points_per_pillar=c.max_points_per_pillar,
            pillar_size=c.pillar_size,
        )
    fusion = {"A": LFPFusion, "B": EqualFusion, "C": CameraOnlyFusion, "D": LFPFusion}[variant]()
    return LFPNet(image, lidar, fusion, LFPHeads(c.embed_dim, c.num_lanes, c.points_per_lane))


@pytest.mark.parametrize("variant", ["A", "B", "C", "D"])
@pytest.mark.parametrize("ego_speed_input", [True, False])
def test_registered_variants_build_the_same_network_as_its_parts(variant: str, ego_speed_input: bool) -> None:
    c = ModelConfig(**{**MICRO.__dict__, "ego_speed_input": ego_speed_input})
    torch.manual_seed(0)
    built = build(variant, c, prior_seed=3)
    after_build = torch.rand(3)
    torch.manual_seed(0)
    reference = _assembled_by_hand(variant, c, prior_seed=3)
    assert [(n, type(m)) for n, m in built.named_modules()] == [(n, type(m)) for n, m in reference.named_modules()]
    ours, theirs = built.state_dict(), reference.state_dict()
    assert list(ours) == list(theirs)
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)
    assert torch.equal(after_build, torch.rand(3))  # the same random numbers drawn while building


@pytest.fixture
def variant_e() -> Iterator[Variant]:
    """A user's variant E: D with equal-weight fusion and a target-point-only condition, registered for one test."""
    variant = Variant(
        frozenset({"CLM", "LFE"}),
        "equal-weight fusion, no speed input",
        fusion=equal_fusion,
        condition=lambda c: TargetPointCondition(c.embed_dim),
    )
    register("E", variant)
    yield variant
    unregister("E")


def test_a_variant_added_from_user_code_is_built_and_offered_by_the_tools(variant_e: Variant) -> None:
    from sweeps.closed_loop import build_parser as closed_loop_parser
    from sweeps.loss_sweep import SweepConfig
    from sweeps.profiles import get_profile

    from lfp_lightning.bench import cli as bench_cli
    from lfp_lightning.cli.quickstart import _parser as quickstart_parser
    from lfp_lightning.closed_loop.cli import build_parser as evaluate_parser

    assert list(VARIANTS) == ["A", "B", "C", "D", "E"] and VARIANTS["E"] is variant_e
    torch.manual_seed(0)
    net = build("E", MICRO)
    assert isinstance(net.fusion, EqualFusion) and isinstance(net.lidar_branch, LidarBranch)
    assert isinstance(net.image_branch.condition_embedding, TargetPointCondition)
    assert isinstance(net.image_branch.lane_prior, CLMLanePrior)
    assert net.eval()(sensor_batch(MICRO)).lanes.points.shape[:2] == (2, MICRO.num_lanes)
    # a Variant object builds without registering it
    assert type(build(Variant(frozenset(), lidar_branch=None, fusion=lambda c: CameraOnlyFusion()), MICRO).fusion) is (
        CameraOnlyFusion
    )

    assert quickstart_parser().parse_args(["--variant", "E"]).variant == "E"
    assert ablations.build_parser().parse_args([]).variants == ["A", "B", "C", "D", "E"]
    assert closed_loop_parser().parse_args(["--variants", "E"]).variants == ["E"]
    assert evaluate_parser().parse_args(["--suite", "short", "--out", "o", "--untrained", "E"]).untrained == ["E"]
    bench_cli._check(bench_cli._parser().parse_args(["--variants", "C,E"]))
    assert SweepConfig("s", "x", Path("."), Path("."), get_profile("test"), variant="E").variant == "E"
    stats = {c.key: (0.5, math.nan, 1) for c in ablations.TABLE_METRICS}
    table = ablations.render_markdown({"D": stats, "E": stats}, "# t")
    assert "| E | ✓ | ✗ | ✓ | 0.50 |" in table and "| **D** | ✓ | ✓ | ✓ | 0.50 |" in table


def test_unknown_variant_names_are_refused_by_the_tools() -> None:
    from lfp_lightning.cli.quickstart import _parser as quickstart_parser

    with pytest.raises(SystemExit):
        quickstart_parser().parse_args(["--variant", "E"])
    with pytest.raises(ValueError, match=r"variant: expected one of \['A', 'B', 'C', 'D'\], got 'E'"):
        build("E")
    with pytest.raises(ValueError, match="variants must be among"):
        ablations.run_ablation(None, Path("."), Path("."), seeds=1, variants=["E"])  # type: ignore[arg-type]


def test_registry_refuses_taken_and_malformed_names_and_foreign_objects() -> None:
    registry = VariantRegistry({"D": VARIANTS["D"]}, entry_points=None)
    with pytest.raises(ValueError, match="already registered"):
        registry.register("D", Variant(frozenset()))
    registry.register("D", VARIANTS["D"])  # the same object again is a no-op
    for name in ("", "E F", "-E", "a/b", "x" * 65):
        with pytest.raises(ValueError, match="a name is 1-64"):
            registry.register(name, Variant(frozenset()))
    with pytest.raises(ValueError, match=r"expected a lfp_lightning\.variants\.Variant"):
        registry.register("E", lambda c: None)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="not registered"):
        registry.unregister("E")
    with pytest.raises(ValueError, match=r"Variant.keeps: expected a subset of \['CLM', 'CQF', 'LFE'\]"):
        Variant(frozenset({"CLM", "XYZ"}))
    assert registry.unregister("D") is VARIANTS["D"] and list(registry) == [] and "D" in VARIANTS


class _Entry:
    """An ``importlib.metadata.EntryPoint`` stand-in."""

    def __init__(self, name: str, value: object) -> None:
        self.name, self.value = name, value

    def load(self) -> object:
        if isinstance(self.value, Exception):
            raise self.value
        return self.value


def test_installed_packages_add_variants_through_entry_points_on_first_read() -> None:
    variant = Variant(frozenset({"CLM"}), "plugin")
    calls: list[int] = []

    def entries() -> list[_Entry]:
        calls.append(1)
        return [_Entry("P", variant)]

    registry = VariantRegistry({"D": VARIANTS["D"]}, entry_points=entries)
    assert calls == []  # nothing is read (or imported) before the registry is used
    assert list(registry) == ["D", "P"] and registry.get_variant("P") is variant and len(registry) == 2
    assert calls == [1]  # read once
    with pytest.raises(ValueError, match="already registered"):
        registry.register("P", Variant(frozenset()))
    broken = VariantRegistry({}, entry_points=lambda: [_Entry("Q", ImportError("no module named 'q'"))])
    with pytest.raises(ValueError, match=r"entry point lfp_lightning.variants:Q: could not be loaded \(ImportError"):
        list(broken)
    wrong = VariantRegistry({}, entry_points=lambda: [_Entry("R", 42)])
    with pytest.raises(ValueError, match=r"entry point lfp_lightning\.variants:R: expected a lfp_lightning\.variants"):
        "R" in wrong  # noqa: B015


def test_the_registry_and_the_sweep_tools_import_without_torch() -> None:
    code = (
        "import sys, lfp_lightning.variants, lfp_lightning.cli.quickstart, sweeps.loss_sweep, sweeps.profiles; "
        "print('torch' in sys.modules)"
    )
    root = ROOT
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root)
    assert out.stdout.strip() == "False"
