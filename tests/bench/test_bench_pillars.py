"""The dynamic-pillar reference, feature counts and the throughput benchmark (quick, tiny inputs)."""

from __future__ import annotations

import numpy as np
import torch

from lfp_lightning.bench.features import count_cells, count_features
from lfp_lightning.bench.pillar_throughput import run_pillar_throughput, subsample
from lfp_lightning.bench.reference_pillars import ReferencePillarNet, reference_pillar_generation
from lfp_lightning.bench.scans import Scan, ring_scan, straight_lane_roi
from lfp_lightning.model.pillars import PillarGrid, pillarize


def _cloud(n: int = 400, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform([-25, -35, -5], [65, 35, 5], (n, 3))  # some points outside the BEV range
    xyz[: n // 2, :2] = rng.uniform([0, 0], [2, 2], (n // 2, 2))  # a dense corner: many points per pillar
    return np.concatenate([xyz, rng.uniform(0, 1, (n, 1))], axis=1).astype(np.float32)


def test_count_cells_matches_a_python_set():
    cloud = _cloud()
    for size in ((0.5, 0.5, 0.5), (0.5, 0.5, 8.0)):
        cells = set()
        for x, y, z, _ in cloud.astype(np.float64):
            if -20 <= x < 60 and -30 <= y < 30 and -4 <= z < 4:
                cells.add(
                    (
                        int(np.floor((x + 20) / size[0])),
                        int(np.floor((y + 30) / size[1])),
                        int(np.floor((z + 4) / size[2])),
                    )
                )
        assert count_cells(cloud, size) == len(cells)


def test_reference_groups_like_pillarize_and_decorates_points():
    cloud = torch.from_numpy(_cloud())
    points, counts = cloud[None], torch.tensor([len(cloud) - 7])  # the last 7 rows are padding
    grid = PillarGrid()
    ref = reference_pillar_generation(points, counts, grid)
    ours = pillarize(points, counts, grid)
    assert ref.num_pillars == int(ours.count[0])
    flat = reference_pillar_generation(points, counts, grid, flat_key=True)
    assert torch.equal(flat.coords, ref.coords) and torch.equal(flat.inverse, ref.inverse)
    assert torch.equal(flat.features, ref.features)
    assert ref.features.shape == (int(ours.points_in_range[0]), 10)
    # point-mean offsets sum to zero inside every pillar
    sums = torch.zeros(ref.num_pillars, 3).index_add_(0, ref.inverse, ref.features[:, 4:7].double().float())
    assert torch.allclose(sums, torch.zeros_like(sums), atol=1e-3)
    # pillar-centre x/y offsets stay within half a pillar
    assert ref.features[:, 7:9].abs().max() <= 0.25 + 1e-5


def test_reference_net_scatter_max_matches_a_loop():
    cloud = torch.from_numpy(_cloud(200, seed=1))
    net = ReferencePillarNet(PillarGrid(), 8).eval()
    with torch.no_grad():
        out = net(cloud[None], torch.tensor([200]))
        ref = reference_pillar_generation(cloud[None], torch.tensor([200]), net.grid)
        x = torch.relu(net.norm(net.linear(ref.features)))
        for m in range(ref.num_pillars):
            assert torch.allclose(out[m], x[ref.inverse == m].max(0).values)


def test_count_features_structure_and_model_agreement():
    scans = [Scan(ring_scan(3000, seed=s), straight_lane_roi(4, 20), "synthetic-test") for s in range(2)]
    result = count_features(scans, num_lanes=6, points_per_lane=20)
    summary = result["summary"]
    assert summary["pillar_counts_agree"] is True and summary["pillar_count_max_abs_diff"] <= 2
    assert summary["scans"] == summary["scans_with_lanes"] == 2
    assert summary["lane_level"]["mean"] == 120  # N_d * N_p, every ROI point keeps a pillar
    assert 0 < summary["lane_level_distinct"]["mean"] <= 120
    assert summary["voxels"]["mean"] >= summary["pillars"]["mean"]
    assert summary["ratio_pillars_over_lane_level"] == summary["pillars"]["mean"] / 120
    assert result["settings"]["sources"] == ["synthetic-test"]


def test_throughput_quick_structure():
    scan = ring_scan(3000)
    assert np.array_equal(subsample(scan, 3000), scan)
    result = run_pillar_throughput(
        scan, "ring", sizes=(500, 3000), num_lanes=3, kept_sweep=(20, 60), warmup=0, repeats=1
    )
    per = result["per_scan_size"]
    assert set(per) == {"500", "3000"}
    for row in per.values():
        assert row["kept_pillars"] == 60 and row["kept_points"] <= 60 * 32
        assert set(row["ms"]) >= {"ours_pillarize", "ours_pillarize_sample", "ref_pillar_generation", "encoder_on_kept"}
        assert row["pillars"] == row["reference_pillars"]
        assert row["speedup_pillarize_vs_ref_generation"] > 0
        assert {"sample_on_pillars", "sample_on_pillars_brute_force"} <= set(row["ms"])
        assert row["speedup_sample_vs_brute_force"] > 0 and set(row["points_per_s"]) == {
            "ours_pillarize",
            "ours_pillarize_sample",
            "ours_lfe_front",
            "ref_pillar_generation",
            "ref_pillar_generation_flat_key",
            "ref_pillar_net",
        }
    assert set(result["scaling"]["encoder_ms_by_kept_pillars"]) == {"20", "60"}
    assert result["scaling"]["scan_growth"] == 6.0
    assert {"pillarize", "pillarize_sample", "ref_pillar_generation"} == set(result["profile_largest_scan"])
