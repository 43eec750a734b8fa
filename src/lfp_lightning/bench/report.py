"""``results/bench.json`` and ``results/bench.md``: the benchmark results, written atomically.

``bench.json`` holds ``{"format": "lfp-bench", "version": 1, "runs": {device: run}}``;
writing a run for one device keeps the runs of the other devices already in
the file (a CPU run here and a GPU run elsewhere end up side by side).
Every run carries its ``machine`` (``machine.machine_info``).
``bench.md`` is rendered from the whole file, with the issue's goals checked
against the measured figures.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lfp_lightning.core.atomic import atomic_write_text

__all__ = ["goals", "merge_run", "render_markdown", "write_results"]

FORMAT, VERSION = "lfp-bench", 1
PAPER = {"latency_ms_D": 51.9, "latency_ms_camera_only": 44.3, "d_over_c": 51.9 / 44.3}


def merge_run(existing: dict[str, Any] | None, device: str, run: dict[str, Any]) -> dict[str, Any]:
    """``existing`` bench.json content (or None) with ``run`` merged in under ``device``.

    The benchmarks in ``run`` replace those of the stored run for ``device``;
    the stored run's other benchmarks stay (``lfp bench --only X`` reruns X).
    """
    runs: dict[str, Any] = {}
    if existing and existing.get("format") == FORMAT and isinstance(existing.get("runs"), dict):
        runs = dict(existing["runs"])
    stored = runs.get(device)
    old: dict[str, Any] = stored if isinstance(stored, dict) else {}
    merged = {**old, **run}
    merged["seconds"] = {**old.get("seconds", {}), **run.get("seconds", {})}
    rerun = set(run.get("seconds", {}))  # a rerun benchmark's old error goes with it
    merged["errors"] = {k: v for k, v in old.get("errors", {}).items() if k not in rerun}
    merged["errors"].update(run.get("errors", {}))
    runs[device] = merged
    return {"format": FORMAT, "version": VERSION, "runs": runs}


def write_results(out_dir: str | Path, device: str, run: dict[str, Any]) -> tuple[Path, Path]:
    """Merge ``run`` into ``out_dir/bench.json`` and re-render ``out_dir/bench.md``; return both paths."""
    out = Path(out_dir)
    json_path, md_path = out / "bench.json", out / "bench.md"
    existing = None
    if json_path.is_file():
        try:
            existing = json.loads(json_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            existing = None  # an unreadable old file is replaced, not merged
    data = merge_run(existing, device, run)
    atomic_write_text(json_path, json.dumps(data, indent=2, sort_keys=False) + "\n")
    atomic_write_text(md_path, render_markdown(data))
    return json_path, md_path


def _f(value: Any, digits: int = 1) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return [*lines, ""]


def goals(data: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's goals with the measured figure and whether it is met (None: not measured)."""
    out: list[dict[str, Any]] = []
    for device, run in data.get("runs", {}).items():
        paper = run.get("latency", {}).get("configs", {}).get("paper", {})
        lat = paper.get("d_over_c")
        if lat:
            value = lat["median_paired_ratio"]
            text = f"{value:.3f} (paired IQR {lat['paired_ratio_q1']:.3f}–{lat['paired_ratio_q3']:.3f}"
            if paper.get("d_over_c_from_sections"):
                text += f"; from the breakdown {paper['d_over_c_from_sections']:.3f}"
            flops = run.get("flops", {}).get("configs", {}).get("paper", {}).get("variants", {})
            if "C" in flops and "D" in flops:
                text += f"; FLOPs {flops['D']['gflops']['total'] / flops['C']['gflops']['total']:.3f}"
            out.append({"goal": f"D/C latency ratio <= 1.10, paper config ({device})", "measured": text + ")",
                        "met": value <= 1.10})  # fmt: skip
        feat = run.get("features", {}).get("summary", {})
        if "ratio_pillars_over_lane_level" in feat:
            value = feat["ratio_pillars_over_lane_level"]
            out.append({"goal": "lane-level pillars >= 5x fewer than pillars", "measured": f"{value:.2f}x",
                        "met": value >= 5.0})  # fmt: skip
        scaling = run.get("pillar_throughput", {}).get("scaling")
        if scaling:
            value, kept = scaling["encoder_on_kept_growth"], scaling["kept_points_growth"]
            text = (f"encoder x{value:.2f} for x{scaling['scan_growth']:.0f} scan points (points in kept pillars "
                    f"x{kept:.2f}, capped at {scaling['kept_points_bound']}); reference x"
                    f"{scaling['reference_pointnet_growth']:.2f}")  # fmt: skip
            # met: the encoder's cost follows what it keeps (within 25 % + noise), not the scan
            out.append({"goal": "LFE cost grows with kept pillars, not scan size", "measured": text,
                        "met": value <= 1.25 * kept + 0.25 and value < 0.5 * scaling["scan_growth"]})  # fmt: skip
        per_size = run.get("pillar_throughput", {}).get("per_scan_size", {})
        if per_size and device == "cpu":
            worst = min(v["speedup_pillarize_vs_ref_generation"] for v in per_size.values())
            out.append({"goal": "pillarisation >= 3x faster than reference (CPU, worst scan size)",
                        "measured": f"{worst:.2f}x", "met": worst >= 3.0})  # fmt: skip
            worst_s = min(v["speedup_pillarize_sample_vs_ref_generation"] for v in per_size.values())
            out.append({"goal": "pillarisation + lane sampling >= 3x faster than reference (CPU, worst size)",
                        "measured": f"{worst_s:.2f}x", "met": worst_s >= 3.0})  # fmt: skip
        sim = run.get("simtown")
        if sim:
            worst = sim["towns"][sim["worst_town"]]["command"]["frames_per_cpu_s"]
            cold = sim.get("worst_town_cold")
            first = (
                (
                    f"; a town's first command on a machine (empty cache): worst "
                    f"{sim['towns'][cold]['cold_command']['frames_per_cpu_s']:.1f} ({cold})"
                )
                if cold
                else ""
            )
            out.append({"goal": f"SimTown >= {sim['goal_frames_per_cpu_s']:.0f} frames per CPU-second, every town "
                        f"({sim['image_size'][0]}x{sim['image_size'][1]}, whole lfp generate, network and mesh "
                        f"cached, median of {sim.get('repeats', 1)} runs)",
                        "measured": f"worst {worst:.1f} ({sim['worst_town']}){first}",
                        "met": worst >= sim["goal_frames_per_cpu_s"]})  # fmt: skip
        for row in run.get("memory", {}).get("rows", []):
            if row.get("mode") != "train":
                continue
            if device == "cpu" and row["config"] == "tiny" and "peak_rss_mib" in row:
                out.append({"goal": f"tiny training < 4 GB RSS (CPU, variant {row['variant']})",
                            "measured": f"{row['peak_rss_mib'] / 1024:.2f} GiB",
                            "met": row["peak_rss_mib"] < 4 * 1024})  # fmt: skip
            if device != "cpu" and row["config"] == "paper":
                met = None if "error" in row else row["peak_allocated_mib"] < 24 * 1024
                measured = row.get("error") or f"{row['peak_allocated_mib'] / 1024:.2f} GiB"
                out.append({"goal": f"paper training batch {row['batch_size']} < 24 GB GPU (variant {row['variant']})",
                            "measured": measured, "met": met})  # fmt: skip
    return out


def _machine(run: dict[str, Any]) -> list[str]:
    m = run.get("machine", {})
    keys = ("device", "cpu_model", "cpu_usable_cores", "torch_threads", "load_average_1m", "torch_version",
            "malloc", "gpu_name", "cuda_version", "time_utc")  # fmt: skip
    return _table(["field", "value"], [[k, _f(m.get(k), 2)] for k in keys if k in m])


def _latency(section: dict[str, Any]) -> list[str]:
    lines = []
    s = section.get("settings", {})
    lines.append(
        f"batch 1, {s.get('precision')}, compile={s.get('compile')}, {s.get('repeats')} interleaved repeats after "
        f"{s.get('warmup_rounds')} warm-up rounds, scan of {s.get('scan_points')} points ({s.get('scan_source')}), "
        f"{s.get('torch_threads')} torch threads."
    )
    lines.append("")
    for config, entry in section.get("configs", {}).items():
        rows = []
        for v, r in entry.get("variants", {}).items():
            ms = r["ms"]
            pillars = f"{r['lidar_pillars']} / {r['lidar_pillars_float32']}" if "lidar_pillars" in r else "—"
            rows.append([v, _f(ms["median"]), f"{_f(ms['q1'])}–{_f(ms['q3'])}", _f(r["fps"], 2), pillars])
        lines.append(f"**{config}**")
        lines.append("")
        lines += _table(["variant", "median ms", "IQR ms", "FPS", "pillars (timed / fp32)"], rows)
        dc = entry.get("d_over_c")
        if dc:
            lines.append(
                f"D/C = {dc['median_paired_ratio']:.3f} (paired per-round median, IQR "
                f"{dc['paired_ratio_q1']:.3f}–{dc['paired_ratio_q3']:.3f}; ratio of medians "
                f"{dc['ratio_of_medians']:.3f}; from the breakdown {_f(entry.get('d_over_c_from_sections'), 3)}); "
                f"LiDAR adds {dc['extra_ms']:.1f} ms (median difference). "
                f"Paper: {PAPER['d_over_c']:.2f} (51.9 vs 44.3 ms, different camera-only model)."
            )
            lines.append("")
        bd = entry.get("breakdown", {})
        if bd:
            names = list(next(iter(bd.values()))["ms"])
            rows = [[n] + [f"{_f(bd[v]['ms'][n], 2)} ({100 * bd[v]['share'][n]:.0f}%)" for v in bd] for n in names]
            rows.append(["total"] + [_f(bd[v]["total_ms"], 1) for v in bd])
            lines.append("Per-module breakdown, median exclusive ms (share of the instrumented total):")
            lines.append("")
            lines += _table(["section", *bd.keys()], rows)
    return lines


def _features(section: dict[str, Any]) -> list[str]:
    s, summary = section.get("settings", {}), section.get("summary", {})
    lines = [f"{summary.get('scans')} scans from {', '.join(s.get('sources', []))}; ROI: {s.get('roi')}.", ""]

    def mean_std(key: str) -> str:
        v = summary.get(key)
        return f"{v['mean']:.0f} ± {v['std']:.0f}" if v else "—"

    paper = section.get("paper_table_iv", {})
    rows = [
        ["LiDAR voxel", "[0.5, 0.5, 0.5]", mean_std("voxels"), str(paper.get("voxels"))],
        ["LiDAR pillar", "[0.5, 0.5, 8]", mean_std("pillars"), str(paper.get("pillars"))],
        ["lane-level pillar (kept)", "[0.5, 0.5, 8]", mean_std("lane_level"), str(paper.get("lane_level"))],
        ["lane-level pillar (distinct)", "[0.5, 0.5, 8]", mean_std("lane_level_distinct"), "—"],
    ]
    lines += _table(["method", "resolution (m)", "features (mean ± std)", "paper"], rows)
    if "ratio_pillars_over_lane_level" in summary:
        lines.append(
            f"Reduction: voxels / lane-level {summary['ratio_voxels_over_lane_level']:.2f}x (paper 7.27x), "
            f"pillars / lane-level {summary['ratio_pillars_over_lane_level']:.2f}x (paper 5.74x); pillars / "
            f"distinct kept {summary['ratio_pillars_over_lane_level_distinct']:.1f}x. Model pillariser agrees "
            f"with numpy counts: {summary.get('pillar_counts_agree')} (largest difference "
            f"{summary.get('pillar_count_max_abs_diff')} pillars, float32 rounding at cell edges)."
        )
        lines.append("")
    return lines


def _throughput(section: dict[str, Any]) -> list[str]:
    s = section.get("settings", {})
    lines = [f"Scans: random subsets of {s.get('scan_source')} ({s.get('source_scan_points')} points); "
             f"ROI {s.get('roi')} ({s.get('kept_pillars')} kept pillars).", ""]  # fmt: skip
    names = [
        "ours_pillarize",
        "ours_pillarize_sample",
        "ours_lfe_front",
        "ref_pillar_generation",
        "ref_pillar_generation_flat_key",
        "ref_pillar_net",
        "encoder_on_kept",
        "reference_pointnet_on_all",
    ]
    per = section.get("per_scan_size", {})
    rows = [[n] + [_f(per[k]["ms"][n]["median"], 2) if n in per[k]["ms"] else "—" for k in per] for n in names]
    rows.append(["non-empty pillars"] + [str(per[k]["pillars"]) for k in per])
    rows.append(["points in kept pillars"] + [str(per[k].get("kept_points")) for k in per])
    rows.append(["pillarize speed-up vs ref"] + [_f(per[k]["speedup_pillarize_vs_ref_generation"], 2) for k in per])
    rows.append(
        ["pillarize speed-up vs flat-key ref"] + [_f(per[k].get("speedup_pillarize_vs_ref_flat_key"), 2) for k in per]
    )
    rows.append(
        ["pillarize+sample speed-up vs ref"]
        + [_f(per[k]["speedup_pillarize_sample_vs_ref_generation"], 2) for k in per]
    )
    rows.append(["LFE front speed-up vs ref net"] + [_f(per[k]["speedup_lfe_front_vs_ref_pillar_net"], 2) for k in per])
    rows.append(["pillarize Mpoints/s"] + [_f(per[k]["points_per_s"]["ours_pillarize"] / 1e6, 2) for k in per])
    lines.append("Median ms per scan size (points):")
    lines.append("")
    lines += _table(["", *per.keys()], rows)
    sc = section.get("scaling", {})
    if sc:
        lines.append(
            f"Scan x{sc['scan_growth']:.0f}: pillar encoder on kept pillars x{sc['encoder_on_kept_growth']:.2f}, "
            f"reference PointNet on all points x{sc['reference_pointnet_growth']:.2f}, pillarize "
            f"x{sc['ours_pillarize_growth']:.2f}, pillarize+sample x{sc['ours_pillarize_sample_growth']:.2f}. "
            f"Encoder ms by kept pillars ({sc['encoder_scan_points_for_kept_sweep']} points): "
            + ", ".join(f"{k}: {v:.2f}" for k, v in sc["encoder_ms_by_kept_pillars"].items())
        )
        lines.append("")
    prof = section.get("profile_largest_scan")
    if prof:
        for name, ops in prof.items():
            lines.append(f"Top ops, {name} (largest scan): " + ", ".join(
                f"{o['op']} {o['self_cpu_ms']:.1f} ms" for o in ops[:5]))  # fmt: skip
        lines.append("")
    return lines


def _memory(section: dict[str, Any]) -> list[str]:
    s = section.get("settings", {})
    lines = [f"Method: {s.get('method')}; train step: {s.get('train_step')}; training batch per config: "
             f"{s.get('train_batch')}.", ""]  # fmt: skip
    if s.get("note"):
        lines += [str(s["note"]), ""]
    rows = []
    for r in section.get("rows", []):
        if "error" in r:
            rows.append([r["config"], r["variant"], r["mode"], str(r["batch_size"]), "error: " + r["error"], ""])
            continue
        peak = r.get("peak_rss_mib", r.get("peak_allocated_mib"))
        extra = r.get("baseline_rss_mib", r.get("peak_reserved_mib"))
        rows.append([r["config"], r["variant"], r["mode"], str(r["batch_size"]), _f(peak, 0), _f(extra, 0)])
    second = "baseline RSS MiB" if s.get("device") == "cpu" else "peak reserved MiB"
    lines += _table(["config", "variant", "mode", "batch", "peak MiB", second], rows)
    return lines


def _flops(section: dict[str, Any]) -> list[str]:
    lines = [f"{section.get('settings', {}).get('not_counted')}.", ""]
    for config, entry in section.get("configs", {}).items():
        variants = entry["variants"]
        names = list(next(iter(variants.values()))["gflops"])
        rows = [[n] + [_f(variants[v]["gflops"][n], 3) for v in variants] for n in names]
        rows.append(["forward ms"] + [_f(variants[v]["forward_ms"], 1) for v in variants])
        rows.append(["achieved GFLOP/s"] + [_f(variants[v]["achieved_gflop_per_s"], 1) for v in variants])
        rows.append(["share of matmul rate"] + [f"{100 * variants[v]['share_of_matmul_rate']:.0f}%" for v in variants])
        mm = entry["matmul"]
        lines.append(f"**{config}** (GFLOPs; dense matmul n={mm['n']}: {mm['gflop_per_s']:.1f} GFLOP/s)")
        lines.append("")
        lines += _table(["section", *variants.keys()], rows)
        extra = entry.get("d_beyond_c")
        if extra:
            rate = "no slower" if extra["gflop_per_s"] is None else f"{extra['gflop_per_s']:.1f} GFLOP/s"
            lines += [
                "",
                f"D's FLOPs beyond C's: {extra['gflop']:.2f} GFLOP in {extra['ms']:.1f} ms more ({rate}, against "
                f"C's own {variants['C']['achieved_gflop_per_s']:.1f} GFLOP/s): D/C by time stays under D/C by "
                "FLOPs only when the added FLOPs run at C's rate or faster.",
                "",
            ]
    return lines


def _simtown(section: dict[str, Any]) -> list[str]:
    from lfp_lightning.simtown.stage_clock import STAGES

    machine = section.get("machine", {})
    repeats = section.get("repeats", 1)
    probes = section.get("host_probe_s", [])
    drift = (f" A fixed CPU probe took {', '.join(f'{1000 * p:.0f}' for p in probes)} ms before the rounds: "
             "the host's own speed moved by that much." if probes else "")  # fmt: skip
    lines = [f"Whole command per town: `{section['command']}` (a child process; CPU = user + system of it and "
             "its children), with a fresh `$LFP_CACHE_DIR`: *first* (once) builds the town's network, lanes and "
             "mesh into the cache, as a town's first command on a machine does; the main columns are the median "
             f"of {repeats} later runs (rounds over all towns), which find them, as every later command does; "
             "*runs* lists each. Stages: one route of the town in the bench process (`RouteRunner.clock`), CPU ms "
             "per frame; `world` is per route (network, cached lanes and mesh, renderer and ray-casting scene of "
             f"the town). Measured {machine.get('time_utc', '?')}, load {_f(machine.get('load_average_1m'), 2)} "
             f"on {_f(machine.get('cpu_usable_cores'))} cores: CPU time grows when other jobs share the cores."
             f"{drift} *Fixed* and *beyond it*: the same command with one frame a route, run in the same rounds, "
             "splits the CPU time into what the command pays whatever its frames (imports, the town's world, SUMO's "
             "start and warm-up of each route) and the rate of the frames themselves.", ""]  # fmt: skip
    stages = [s for s in STAGES if s != "world"]
    rows = []
    for town, entry in section["towns"].items():
        c, st = entry["command"], entry["stage_ms_per_frame"]
        cold = entry.get("cold_command")
        first = f"{cold['frames_per_cpu_s']:.1f}" if cold else "—"
        runs = " / ".join(f"{run['frames_per_cpu_s']:.1f}" for run in entry.get("command_runs", [c]))
        split = entry.get("split")
        fixed = [_f(split["fixed_cpu_s"], 2), _f(split["frames_per_cpu_s_beyond_fixed"], 1)] if split else ["—"] * 2
        rows.append([f"`{town}`", f"{c['frames_per_cpu_s']:.1f}", runs, f"{c['cpu_s']:.1f}", f"{c['wall_s']:.1f}",
                     *fixed, first, *[f"{st[s]:.1f}" for s in stages], f"{st['world_per_route']:.0f}"])  # fmt: skip
    header = ["town", "frames / CPU-s", "runs", "CPU s", "wall s", "fixed CPU s", "beyond it: frames / CPU-s",
              "first: frames / CPU-s", *[f"{s} ms" for s in stages], "world ms / route"]  # fmt: skip
    return [*lines, *_table(header, rows)]


SECTIONS: dict[str, tuple[str, Callable[[dict[str, Any]], list[str]]]] = {
    "latency": ("Latency and FPS (Table III)", _latency),
    "features": ("LiDAR feature counts (Table IV)", _features),
    "pillar_throughput": ("Pillarisation + lane-level sampling throughput", _throughput),
    "memory": ("Memory", _memory),
    "flops": ("FLOPs", _flops),
    "simtown": ("SimTown generation speed", _simtown),
}


def render_markdown(data: dict[str, Any]) -> str:
    """The whole ``bench.json`` content as a Markdown report."""
    lines = ["# lfp-lightning efficiency benchmarks", "", "Written by `lfp bench` (see `lfp_lightning.bench`).", ""]
    checked = goals(data)
    if checked:
        lines += ["## Goals", ""]
        marks = {True: "met", False: "NOT met", None: "not measured"}
        lines += _table(["goal", "measured", "status"], [[g["goal"], g["measured"], marks[g["met"]]] for g in checked])
    for device, run in data.get("runs", {}).items():
        lines += [f"## Run on {device}", "", "### Machine", "", *_machine(run)]
        for key, (title, render) in SECTIONS.items():
            if key in run:
                lines += [f"### {title}", "", *render(run[key])]
            elif key in run.get("skipped", {}):
                lines += [f"### {title}", "", f"Not run: {run['skipped'][key]}", ""]
    return "\n".join(lines).rstrip() + "\n"
