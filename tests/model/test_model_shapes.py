"""LFPNet output shapes for the tiny and paper configurations, and the LFE pillar budget."""

from __future__ import annotations

import pytest
import torch

from lfp_lightning.core.structures import LFPOutput
from lfp_lightning.model import LidarBranch
from lfp_lightning.variants import PRESETS, build
from model_helpers import MICRO, sensor_batch


def _check_shapes(out: LFPOutput, batch: int, n_d: int, n_p: int) -> None:
    p = n_p // 2
    lanes = out.lanes.validate()
    assert lanes.points.shape == (batch, n_d, 2, p, 3)
    assert lanes.occ.shape == lanes.plan.shape == (batch, n_d, 2, p)
    assert lanes.intersection.shape == lanes.direction.shape == lanes.exist.shape == (batch, n_d)
    assert out.lane_prior.shape == (batch, n_d, n_p, 3)
    assert out.lane_weight.shape == (batch, n_d)
    assert ((out.lane_weight > 0) & (out.lane_weight < 1)).all()
    assert out.speed.shape == (batch,) and out.signal.shape == (batch, 4)
    low, high = torch.tensor([-20.0, -30.0, -4.0]), torch.tensor([60.0, 30.0, 4.0])
    assert ((out.lane_prior >= low) & (out.lane_prior <= high)).all()


@pytest.mark.parametrize("variant", ["A", "B", "C", "D"])
def test_tiny_output_shapes(variant: str) -> None:
    config = PRESETS["tiny"]
    torch.manual_seed(0)
    net = build(variant, config).eval()
    with torch.no_grad():
        out = net(sensor_batch(config, batch=2))
    _check_shapes(out, 2, config.num_lanes, config.points_per_lane)
    if variant != "C":
        assert out.lidar is not None
        assert out.lidar.kept_pillars.tolist() == [config.num_lanes * config.points_per_lane] * 2
        assert not out.lidar.empty.any()


def test_paper_lfe_keeps_exactly_600_pillars() -> None:
    config = PRESETS["paper"]
    torch.manual_seed(0)
    branch = LidarBranch(embed_dim=config.embed_dim, num_layers=config.num_layers, num_heads=config.num_heads).eval()
    sensors = sensor_batch(config, batch=2, points=20000)
    prior = torch.rand(2, config.num_lanes, config.points_per_lane, 3) * torch.tensor([80.0, 60.0, 8.0])
    prior = prior + torch.tensor([-20.0, -30.0, -4.0])
    with torch.no_grad():
        features = branch.encode(sensors, prior)
    assert features.lane_features.shape == (2, 30, 20, 64)
    assert features.diagnostics.kept_pillars.tolist() == [600, 600]
    assert (features.diagnostics.pillars > 600).all()  # many more non-empty pillars than kept ones
    assert (features.diagnostics.unique_pillars <= 600).all()
    assert features.query.shape == features.memory.shape == (2, 600, config.embed_dim)


def test_paper_config_forward_batch_one() -> None:
    config = PRESETS["paper"]
    torch.manual_seed(0)
    net = build("D", config).eval()
    assert sum(p.numel() for p in net.parameters()) > 30_000_000  # resnet50 + 6+6+6 transformer layers
    with torch.no_grad():
        out = net(sensor_batch(config, batch=1, points=20000))
    _check_shapes(out, 1, 30, 20)
    assert out.lidar is not None and out.lidar.kept_pillars.tolist() == [600]


@pytest.mark.parametrize("counts", ["empty", "out_of_range"])
def test_empty_lidar_is_valid_input(counts: str) -> None:
    torch.manual_seed(0)
    net = build("D", MICRO).eval()
    sensors = sensor_batch(MICRO, batch=2)
    if counts == "empty":
        sensors.lidar_counts = torch.tensor([0, sensors.lidar_counts[1]])
    else:
        sensors.lidar[0, :, 0] = 500.0  # every point of sample 0 far ahead of the BEV range
    with torch.no_grad():
        out = net(sensors)
    assert out.lidar is not None and out.lidar.empty.tolist() == [True, False]
    assert int(out.lidar.kept_pillars[0]) == 0
    assert all(torch.isfinite(t).all() for t in (out.lanes.points, out.lanes.exist, out.speed, out.signal))


def test_image_shape_error_names_field() -> None:
    net = build("C", MICRO)
    sensors = sensor_batch(MICRO, batch=1)
    sensors.images = sensors.images[:, :1]
    with pytest.raises(ValueError, match=r"SensorBatch\.images"):
        net(sensors)


def _forward_of_net_built_with(seed: int) -> LFPOutput:
    torch.manual_seed(seed)
    net = build("D", MICRO).eval()
    with torch.no_grad():
        return net(sensor_batch(MICRO))  # the inputs carry their own fixed seed


def test_same_seed_builds_the_same_network() -> None:
    """Two builds from seed 0 (with other random draws between them) agree exactly; seed 1 gives another net."""
    a = _forward_of_net_built_with(0)
    torch.rand(1000)  # draws between the builds must not matter: a build depends on its seed alone
    b = _forward_of_net_built_with(0)
    c = _forward_of_net_built_with(1)
    assert torch.equal(a.lanes.points, b.lanes.points) and torch.equal(a.signal, b.signal)
    assert not torch.equal(a.lanes.points, c.lanes.points)


def test_parts_that_disagree_on_shared_sizes_are_refused_together() -> None:
    from lfp_lightning.model import ImageBranch, LFPFusion, LFPHeads, LFPNet, LidarBranch

    image = ImageBranch(num_views=2, embed_dim=32, num_lanes=4, points_per_lane=8)
    lidar = LidarBranch(embed_dim=64, bev_min=(-20.0, -30.0, -4.0), bev_max=(40.0, 30.0, 4.0))
    expected = (
        r"embed_dim: image_branch=32, image_branch.lane_prior=32, lidar_branch=64, heads=16; "
        r"num_lanes: image_branch=4, image_branch.lane_prior=4, heads=6; "
        r"bev_range: .*lidar_branch=\(\(-20.0, -30.0, -4.0\), \(40.0"
    )
    with pytest.raises(ValueError, match=expected):
        LFPNet(image, lidar, LFPFusion(), LFPHeads(embed_dim=16, num_lanes=6, points_per_lane=8))


def test_a_lane_prior_of_another_embed_dim_is_refused_at_construction() -> None:
    """A 32-vs-64 config (the prior's own ``embed_dim``) fails in ``LFPNet``, not deep inside the first forward."""
    from lfp_lightning.model import CLMLanePrior, ImageBranch, LFPFusion, LFPHeads, LFPNet, LidarBranch

    sizes = {"num_views": 2, "num_lanes": 4, "points_per_lane": 8}
    image = ImageBranch(embed_dim=64, lane_prior=CLMLanePrior(embed_dim=32, **sizes), **sizes)
    message = r"parts disagree on sizes they must share — embed_dim: image_branch=64, image_branch.lane_prior=32, "
    with pytest.raises(ValueError, match=message + r"lidar_branch=64, heads=64$"):
        LFPNet(image, LidarBranch(embed_dim=64), LFPFusion(), LFPHeads(embed_dim=64, num_lanes=4, points_per_lane=8))
