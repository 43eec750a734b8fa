"""Benchmark plumbing: timing summaries, interleaving, scans, report writing and goals."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lfp_lightning.bench.machine import machine_info
from lfp_lightning.bench.report import goals, merge_run, render_markdown, write_results
from lfp_lightning.bench.scans import fill_lane_slots, ring_scan, straight_lane_roi
from lfp_lightning.bench.timing import interleaved_samples, summarize


def test_summarize_matches_numpy_percentiles():
    rng = np.random.default_rng(0)
    values = rng.uniform(0.01, 0.2, 17).tolist()
    s = summarize(values)
    expected = np.percentile(np.array(values) * 1000, [25, 50, 75])
    assert s["q1"] == pytest.approx(expected[0])
    assert s["median"] == pytest.approx(expected[1])
    assert s["q3"] == pytest.approx(expected[2])
    assert s["iqr"] == pytest.approx(expected[2] - expected[0])
    assert s["n"] == 17 and s["min"] <= s["median"] <= s["max"]
    with pytest.raises(ValueError, match="no samples"):
        summarize([])


def test_interleaving_alternates_order_and_counts_rounds():
    calls: list[str] = []
    fns = {name: (lambda name=name: calls.append(name)) for name in ("C", "D")}
    samples = interleaved_samples(fns, torch.device("cpu"), warmup=1, repeats=4)
    assert {k: len(v) for k, v in samples.items()} == {"C": 4, "D": 4}
    assert calls == ["C", "D", "C", "D", "D", "C", "C", "D", "D", "C"]  # warm-up round, then alternating
    with pytest.raises(ValueError, match="repeats"):
        interleaved_samples(fns, torch.device("cpu"), warmup=0, repeats=0)


def test_ring_scan_has_the_asked_size_and_sane_geometry():
    scan = ring_scan(1234, seed=3)
    assert scan.shape == (1234, 4) and scan.dtype == np.float32
    assert np.isfinite(scan).all()
    assert scan[:, 2].min() > -0.2  # nothing below the ground plane (2 cm noise)
    assert np.array_equal(scan, ring_scan(1234, seed=3))


def test_straight_roi_layout_and_slot_filling():
    roi = straight_lane_roi(3, 20)
    assert roi.shape == (3, 20, 3)
    assert np.allclose(roi[:, :10, 1] - roi[:, 10:, 1], 3.5)  # left edge 3.5 m left of the right edge
    filled = fill_lane_slots(roi[:2], 5)
    assert filled.shape == (5, 20, 3) and np.array_equal(filled[4], roi[0])
    with pytest.raises(ValueError, match="no lanes"):
        fill_lane_slots(roi[:0], 5)


def _run(device: str, ratio: float, lane_ratio: float) -> dict:
    return {
        "machine": machine_info("cpu"),
        "latency": {
            "configs": {
                "paper": {
                    "d_over_c": {
                        "median_paired_ratio": ratio,
                        "paired_ratio_q1": ratio,
                        "paired_ratio_q3": ratio,
                        "ratio_of_medians": ratio,
                        "extra_ms": 1.0,
                    }
                }
            }
        },
        "features": {
            "summary": {
                "ratio_pillars_over_lane_level": lane_ratio,
                "ratio_voxels_over_lane_level": 7.0,
                "ratio_pillars_over_lane_level_distinct": 30.0,
            }
        },
        "memory": {
            "rows": [{"config": "tiny", "variant": "D", "mode": "train", "batch_size": 2, "peak_rss_mib": 5000.0}]
        },
    }


def test_goals_compare_the_measured_figures():
    checked = {g["goal"]: g for g in goals(merge_run(None, "cpu", _run("cpu", 1.05, 4.0)))}
    assert checked["D/C latency ratio <= 1.10, paper config (cpu)"]["met"] is True
    assert checked["lane-level pillars >= 5x fewer than pillars"]["met"] is False
    assert checked["tiny training < 4 GB RSS (CPU, variant D)"]["met"] is False
    assert checked["D/C latency ratio <= 1.10, paper config (cpu)"]["measured"].startswith("1.050 (paired IQR")


def test_write_results_merges_devices_atomically(tmp_path):
    write_results(tmp_path, "cpu", _run("cpu", 1.2, 6.0))
    write_results(tmp_path, "cuda", _run("cuda", 1.08, 6.0))
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["format"] == "lfp-bench" and set(data["runs"]) == {"cpu", "cuda"}
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp file left
    md = (tmp_path / "bench.md").read_text()
    assert "## Run on cpu" in md and "## Run on cuda" in md and "NOT met" in md
    (tmp_path / "bench.json").write_text("{broken")  # an unreadable old file is replaced
    write_results(tmp_path, "cpu", _run("cpu", 1.2, 6.0))
    assert set(json.loads((tmp_path / "bench.json").read_text())["runs"]) == {"cpu"}
    assert render_markdown({"runs": {}}).startswith("# lfp-lightning")


def test_machine_info_names_the_machine():
    info = machine_info("cpu")
    for key in ("cpu_model", "torch_version", "torch_threads", "device", "cpu_usable_cores"):
        assert info[key] not in (None, "")
    assert info["device"] == "cpu"


def test_merge_keeps_other_benchmarks_of_the_same_device():
    first = merge_run(None, "cpu", {"latency": {"a": 1}, "errors": {"memory": "boom"}, "seconds": {"memory": 1.0}})
    second = merge_run(first, "cpu", {"memory": {"rows": []}, "errors": {}, "seconds": {"memory": 2.0}})
    run = second["runs"]["cpu"]
    assert run["latency"] == {"a": 1} and run["memory"] == {"rows": []}
    assert run["errors"] == {} and run["seconds"] == {"memory": 2.0}


def test_flops_section_states_the_rate_of_the_added_flops():
    def variant(gflop: float, ms: float) -> dict[str, object]:
        return {"gflops": {"total": gflop}, "forward_ms": ms, "achieved_gflop_per_s": gflop / ms * 1000,
                "share_of_matmul_rate": 1.0}  # fmt: skip

    entry = {"variants": {"C": variant(100.0, 800.0), "D": variant(110.0, 900.0)},
             "matmul": {"n": 1024, "gflop_per_s": 80.0},
             "d_beyond_c": {"gflop": 10.0, "ms": 100.0, "gflop_per_s": 100.0}}  # fmt: skip
    md = render_markdown({"runs": {"cpu": {"machine": {}, "flops": {"configs": {"paper": entry}}}}})
    assert "D's FLOPs beyond C's: 10.00 GFLOP in 100.0 ms more (100.0 GFLOP/s, against C's own 125.0 GFLOP/s)" in md
