"""The LiDAR branch's inference path (distinct pillars once, distinct memory rows once) against the plain modules."""

from __future__ import annotations

import pytest
import torch

from lfp_lightning.core.structures import SensorBatch
from lfp_lightning.model.lane_sampling import sample_lane_pillars
from lfp_lightning.model.lidar_branch import LidarBranch, distinct_rows
from lfp_lightning.model.pillars import pillarize
from lfp_lightning.model.transformer_inference import decoder_inference
from model_helpers import random_lidar


def _repeated_memory(g: torch.Generator, b: int, m: int, e: int, distinct: tuple[int, ...]) -> torch.Tensor:
    """``[B, M, E]`` whose sample ``i`` has ``distinct[i]`` distinct rows (each used at least once)."""
    rows = []
    for u in distinct:
        pool = torch.randn(u, e, generator=g)
        pick = torch.cat([torch.arange(u), torch.randint(0, u, (m - u,), generator=g)])
        rows.append(pool[pick[torch.randperm(m, generator=g)]])
    return torch.stack(rows)


def _assert_counts(memory: torch.Tensor, distinct: tuple[int, ...]) -> None:
    """``distinct_rows(memory)`` gives each sample's distinct rows once, weighted by how often each occurs."""
    found = distinct_rows(memory)
    assert found is not None
    rows, bias = found
    b, m, e = memory.shape
    assert rows.shape == (b, max(distinct), e) and bias.shape == (b, 1, 1, max(distinct))
    assert rows.dtype == memory.dtype and bias.dtype == memory.dtype
    for s, u in enumerate(distinct):
        mult = bias[s, 0, 0].float().exp()
        assert torch.isfinite(bias[s, 0, 0, :u]).all() and (mult[u:] == 0).all()  # padding: -inf, weight 0
        for r in range(u):
            expected = int((memory[s] == rows[s, r]).all(-1).sum())
            if memory.element_size() >= 4:
                assert round(float(mult[r])) == expected
            else:  # a 16-bit log(count) keeps 8 (bf16) or 11 (fp16) bits: within 1.6 % of the count
                assert float(mult[r]) == pytest.approx(expected, rel=0.016)
        assert float(mult.sum()) == pytest.approx(m, rel=0.016)


def test_distinct_rows_counts_every_repeat() -> None:
    g = torch.Generator().manual_seed(0)
    _assert_counts(_repeated_memory(g, 2, 30, 8, (5, 12)), (5, 12))
    assert distinct_rows(torch.randn(2, 30, 8, generator=g)) is None  # nothing repeats


def test_decoder_inference_equals_the_decoder_module() -> None:
    g = torch.Generator().manual_seed(1)
    torch.manual_seed(1)
    branch = LidarBranch(embed_dim=32, num_layers=2, num_heads=4, dropout=0.1).eval()
    query = torch.randn(2, 40, 32, generator=g)
    for memory in (_repeated_memory(g, 2, 40, 32, (7, 23)), torch.randn(2, 40, 32, generator=g)):
        with torch.no_grad():
            expected = branch.block(query, memory)
            got = decoder_inference(branch.block, query, memory)
            assert torch.allclose(got, expected, atol=1e-5, rtol=1e-5)
            assert torch.allclose(branch.refine(query, memory), expected, atol=1e-5, rtol=1e-5)
    branch.train()  # training keeps the module (dropout acts per key)
    torch.manual_seed(3)
    trained = branch.refine(query, memory)
    torch.manual_seed(3)
    assert torch.equal(trained, branch.block(query, memory))


def test_eval_encode_runs_each_distinct_pillar_once_with_the_same_result() -> None:
    """Two samples with many pillars (slot numbers beyond N_d * N_p) and ROI points sharing pillars."""
    g = torch.Generator().manual_seed(2)
    torch.manual_seed(2)
    branch = LidarBranch(embed_dim=32, num_layers=1, num_heads=4).eval()
    lidar = random_lidar(g, 2, 4000)
    counts = torch.tensor([4000, 2500])
    sensors = SensorBatch(
        images=torch.zeros(2, 1, 3, 8, 8, dtype=torch.uint8),
        intrinsics=torch.eye(3).expand(2, 1, 3, 3),
        extrinsics=torch.eye(4).expand(2, 1, 4, 4),
        lidar=lidar,
        lidar_counts=counts,
        target_point=torch.zeros(2, 2),
        ego_speed=torch.zeros(2),
    )
    prior = torch.rand(2, 6, 20, 3, generator=g) * torch.tensor([80.0, 60.0, 8.0]) + torch.tensor([-20.0, -30.0, -4.0])
    pillars = pillarize(lidar, counts, branch.grid)
    q = prior.shape[1] * prior.shape[2]
    for i, offset in enumerate((q, 2 * q, q + 1, 3 * q)):  # sample 0 at slot s + offset, sample 1 at slot s
        prior[0, 0, i] = pillars.center[0, 5 + offset]
        prior[1, 0, i] = pillars.center[1, 5]
    prior[:, 3:] = prior[:, :3]  # half the ROI points repeat: their pillars repeat
    with torch.no_grad():
        features = branch.encode(sensors, prior)
        kept = sample_lane_pillars(prior, pillars, branch.grid)
        assert int(kept.index[0, :4].min()) > q  # slots beyond Q: (sample, slot) keys must not collide
        expected = branch.pillar_encoder(kept.points, kept.point_mask, kept.center)
        assert torch.allclose(features.lane_features.flatten(1, 2), expected, atol=1e-6)
        assert torch.equal(features.lane_features[:, 3:], features.lane_features[:, :3])
        query = torch.randn(2, 120, 32, generator=g)
        assert torch.allclose(
            branch.refine(query, features.memory), branch.block(query, features.memory), atol=1e-5, rtol=1e-5
        )


def test_distinct_rows_and_decoder_inference_in_half_precision() -> None:
    """bf16-mixed (the ``full`` profile) hands the decoder 16-bit memory: the same rows, counts and result."""
    g = torch.Generator().manual_seed(4)
    memory = _repeated_memory(g, 2, 300, 8, (5, 12))  # a row repeated more than 256 times: exact counts in bf16
    for dtype in (torch.bfloat16, torch.float16, torch.float64):
        _assert_counts(memory.to(dtype), (5, 12))
    with pytest.raises(TypeError, match="not a 2-, 4- or 8-byte float"):
        distinct_rows(torch.zeros(1, 2, 2, dtype=torch.uint8))
    torch.manual_seed(4)
    branch = LidarBranch(embed_dim=32, num_layers=2, num_heads=4).eval()
    query = torch.randn(2, 40, 32, generator=g)
    memory = _repeated_memory(g, 2, 40, 32, (7, 23)).bfloat16()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        expected = branch.block(query, memory)
        got = branch.refine(query, memory)  # distinct rows of the bf16 memory, then decoder_inference
    assert got.dtype == expected.dtype
    assert torch.allclose(got.float(), expected.float(), atol=0.05, rtol=0.05)
    assert (got.float() - expected.float()).abs().mean() < 0.01


def test_lidar_branch_compiles_under_inference_mode() -> None:
    """``torch.compile`` (``lfp bench --compile``) traces the lane-level sampling and the LiDAR block under
    ``torch.inference_mode``, with the eager result: the sampling's own inference-mode block steps aside."""
    g = torch.Generator().manual_seed(6)
    torch.manual_seed(6)
    branch = LidarBranch(embed_dim=32, num_layers=1, num_heads=4).eval()
    lidar = random_lidar(g, 1, 3000)
    sensors = SensorBatch(
        images=torch.zeros(1, 1, 3, 8, 8, dtype=torch.uint8),
        intrinsics=torch.eye(3).expand(1, 1, 3, 3),
        extrinsics=torch.eye(4).expand(1, 1, 4, 4),
        lidar=lidar,
        lidar_counts=torch.tensor([3000]),
        target_point=torch.zeros(1, 2),
        ego_speed=torch.zeros(1),
    )
    prior = torch.rand(1, 4, 20, 3, generator=g) * torch.tensor([80.0, 60.0, 8.0]) + torch.tensor([-20.0, -30.0, -4.0])
    query = torch.randn(1, 80, 32, generator=g)

    def run(s: SensorBatch, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return branch.refine(q, branch.encode(s, p).memory)

    with torch.inference_mode():
        expected = run(sensors, prior, query)
        got = torch.compile(run, backend="aot_eager")(sensors, prior, query)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
