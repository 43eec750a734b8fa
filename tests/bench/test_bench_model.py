"""Latency, per-module breakdown, FLOPs, memory and the CLI in quick mode (tiny config, tiny scans)."""

from __future__ import annotations

import json
import time

import pytest
import torch

from lfp_lightning.bench import cli
from lfp_lightning.bench.flops import beyond, count_module_flops, run_flops
from lfp_lightning.bench.inputs import make_batch, make_sensors
from lfp_lightning.bench.latency import run_latency
from lfp_lightning.bench.memory import run_memory, training_batch_sizes
from lfp_lightning.bench.scans import ring_scan
from lfp_lightning.bench.sections import SECTIONS, SectionTimer
from lfp_lightning.model import lidar_branch as lidar_branch_module
from lfp_lightning.model.pillars import pillarize
from lfp_lightning.variants import build, resolve_config

SMALL = {**resolve_config("tiny").__dict__, "image_size": (64, 128)}


@pytest.fixture(scope="module")
def sensors():
    return make_sensors(resolve_config(SMALL), 1, ring_scan(2000))


def test_section_timer_times_every_section_and_restores_the_model(sensors):
    torch.manual_seed(0)
    net = build("D", SMALL).eval()
    with torch.inference_mode():
        before = net(sensors).lanes.points
        with SectionTimer(net, torch.device("cpu")) as timer:
            during = net(sensors).lanes.points
        after = net(sensors).lanes.points
    assert torch.equal(before, during) and torch.equal(before, after)
    assert set(timer.seconds) == set(SECTIONS)
    assert all(timer.seconds[s] > 0 for s in ("backbone", "clm", "pillarisation", "sampling", "lfe_lidar_block"))
    assert "forward" not in vars(net) and "encode" not in vars(net.lidar_branch)
    assert lidar_branch_module.pillarize is pillarize


@pytest.mark.slow  # a timing assertion: on a loaded machine the 5 % can fail without a bug
def test_section_times_add_up_to_the_forward_wall_time(sensors):
    torch.manual_seed(0)
    net = build("D", SMALL).eval()
    with torch.inference_mode(), SectionTimer(net, torch.device("cpu")) as timer:
        start = time.perf_counter()
        net(sensors)
        wall = time.perf_counter() - start
    assert sum(timer.seconds.values()) == pytest.approx(wall, rel=0.05, abs=2e-3)


def test_breakdown_rounds_take_the_variants_in_turn(monkeypatch, sensors):
    """The instrumented pass alternates the variants round by round (a slow phase hits all of them), and each
    variant's sections come from its own timer only."""
    from lfp_lightning.bench import latency

    order: list[str] = []
    made = latency._forward_fn

    def recording(net, sensors, device, bf16):
        run = made(net, sensors, device, bf16)
        name = "D" if net.lidar_branch is not None else "C"
        return lambda: (order.append(name), run())[1]

    monkeypatch.setattr(latency, "_forward_fn", recording)
    nets = {v: build(v, SMALL).eval() for v in ("C", "D")}
    out = latency._breakdown(nets, sensors, torch.device("cpu"), bf16=False, repeats=3)
    assert order == ["C", "D"] + ["C", "D"] * 3  # warm-up, then rounds
    assert out["C"]["ms"]["pillarisation"] == 0.0 and out["D"]["ms"]["pillarisation"] > 0.0
    assert out["D"]["lidar_total_ms"] > 0.0 and out["C"]["lidar_total_ms"] == 0.0


def test_latency_quick_structure():
    result = run_latency(
        {"small": SMALL}, ring_scan(2000), "ring", variants=["C", "D"], warmup=0, repeats=1, breakdown_repeats=1
    )
    entry = result["configs"]["small"]
    assert set(entry["variants"]) == {"C", "D"}
    for v in entry["variants"].values():
        assert v["ms"]["n"] == 1 and v["fps"] == pytest.approx(1000 / v["ms"]["median"])
    assert set(entry["d_over_c"]) >= {"ratio_of_medians", "median_paired_ratio", "extra_ms"}
    assert entry["breakdown"]["C"]["ms"]["pillarisation"] == 0.0  # the camera-only model never pillarises
    assert entry["breakdown"]["D"]["ms"]["pillarisation"] > 0.0
    assert entry["d_over_c_from_sections"] > 1.0
    assert entry["variants"]["D"]["lidar_pillars"] == entry["variants"]["D"]["lidar_pillars_float32"] > 0
    assert "lidar_pillars" not in entry["variants"]["C"]
    assert result["settings"]["batch_size"] == 1 and result["settings"]["interleaved"] is True
    with pytest.raises(ValueError, match="variants"):
        run_latency(["tiny"], ring_scan(100), "ring", variants=["E"])


def test_flop_counter_counts_linear_and_attention():
    layer = torch.nn.TransformerEncoderLayer(16, 2, 32, dropout=0.0, batch_first=True).eval()
    x = torch.randn(1, 10, 16)
    flops = count_module_flops(layer, x)["Global"]
    linear = 2 * 10 * (3 * 16 * 16 + 16 * 16 + 2 * 16 * 32)  # in/out projections and the feed-forward
    attention = 2 * 2 * 10 * 10 * 16  # scores and weighted sum
    assert flops == linear + attention


def test_flops_quick_structure():
    result = run_flops({"small": SMALL}, ring_scan(2000), variants=["C", "D"], warmup=0, repeats=1)
    entry = result["configs"]["small"]
    gflops = entry["variants"]["C"]["gflops"]
    assert gflops["total"] >= gflops["backbone"] > 0 and gflops["lfe_encoder"] == 0
    assert gflops["lfe_lidar_block"] == 0
    assert entry["matmul"]["gflop_per_s"] > 0 and entry["variants"]["C"]["achieved_gflop_per_s"] > 0
    d = entry["variants"]["D"]["gflops"]  # the LiDAR block runs its eval path (no block.forward): still counted
    assert d["lfe_lidar_block"] > 0 and d["lfe_encoder"] > 0
    named = ("backbone", "clm", "lfe_encoder", "lfe_lidar_block", "heads")
    assert sum(d[s] for s in named) == pytest.approx(d["total"], rel=1e-6)  # every counted FLOP in a section
    assert d["total"] - gflops["total"] == pytest.approx(d["lfe_encoder"] + d["lfe_lidar_block"], rel=1e-6)
    extra = entry["d_beyond_c"]
    assert extra["gflop"] == pytest.approx(d["total"] - gflops["total"])
    assert extra["ms"] == entry["variants"]["D"]["forward_ms"] - entry["variants"]["C"]["forward_ms"]


def test_beyond_is_the_rate_of_the_added_flops():
    base = {"gflops": {"total": 100.0}, "forward_ms": 800.0}
    assert beyond(base, {"gflops": {"total": 110.0}, "forward_ms": 900.0}) == pytest.approx(
        {"gflop": 10.0, "ms": 100.0, "gflop_per_s": 100.0}
    )
    assert beyond(base, {"gflops": {"total": 110.0}, "forward_ms": 790.0})["gflop_per_s"] is None  # host noise


def test_memory_quick_structure_fresh_process():
    result = run_memory(["tiny"], ["C"], ring_scan(2000), "ring", modes=("inference",))
    (row,) = result["rows"]
    assert "error" not in row, row
    assert row["peak_rss_mib"] >= row["baseline_rss_mib"] > 50
    assert training_batch_sizes(["tiny", "paper"]) == {"tiny": 2, "paper": 8}


def test_training_batch_runs_a_loss(sensors):
    batch = make_batch(resolve_config(SMALL), 2, ring_scan(500))
    assert batch.labels is not None and batch.labels.lanes.valid.sum() == 2 * 6


def test_cli_rejects_bad_arguments(capsys):
    assert cli.main(["--configs", "huge"]) == 2
    assert "--configs" in capsys.readouterr().err
    assert cli.main(["--only", "nothing"]) == 2
    assert cli.main(["--repeats", "0"]) == 2
    assert "--repeats: expected >= 1, got 0" in capsys.readouterr().err
    assert cli.main(["--warmup", "-1"]) == 2


def test_cli_quick_latency_writes_results(tmp_path):
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        code = cli.main(
            [
                "--quick",
                "--configs",
                "tiny",
                "--variants",
                "C,D",
                "--only",
                "latency",
                "--repeats",
                "1",
                "--warmup",
                "0",
                "--out",
                str(tmp_path),
            ]
        )
        assert torch.get_num_threads() == 2  # the caller's thread count comes back
    finally:
        torch.set_num_threads(threads)
    assert code == 0
    run = json.loads((tmp_path / "bench.json").read_text())["runs"]["cpu"]
    assert run["errors"] == {} and "latency" in run and run["machine"]["torch_threads"] == 1
    assert "Latency and FPS" in (tmp_path / "bench.md").read_text()
