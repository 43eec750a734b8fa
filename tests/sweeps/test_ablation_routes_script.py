"""``scripts/lab/ablation_routes.py``: status counts, paired per-route DS differences and fusion weights of a driven
ablation, checked against numbers computed here by hand."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lfp_lightning.closed_loop.scoring.results import results_document, write_results
from lfp_lightning.closed_loop.scoring.score_types import RouteScore, RouteStatus
from paths import load_script


def _write(path: Path, completions: list[float], status: RouteStatus = RouteStatus.COMPLETED) -> None:
    scores = [
        RouteScore(f"short_{i:02d}", status, completion, 1.0, 100.0, 10.0) for i, completion in enumerate(completions)
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    write_results(path, results_document(scores, len(scores)))


def test_paired_differences_status_counts_and_fusion_weights(tmp_path: Path, capsys) -> None:
    root = tmp_path / "cpu-e4"
    ds = {("D", 0): [80.0, 20.0, 50.0], ("C", 0): [60.0, 30.0, 50.0], ("D", 1): [90.0, 10.0, 0.0],
          ("C", 1): [40.0, 10.0, 5.0]}  # fmt: skip
    for (variant, seed), values in ds.items():
        status = RouteStatus.BLOCKED if variant == "C" else RouteStatus.COMPLETED
        _write(root / f"{variant}_seed{seed}" / "closed_loop_short_p4" / f"{variant}.json", values, status)
        alphas = {f"test_fusion_alpha_slot{k}": 0.1 * (k + 1) + seed * 0.1 for k in range(2)} if variant == "D" else {}
        (root / f"{variant}_seed{seed}" / "result.json").write_text(json.dumps({"test": alphas}))
    _write(root / "references" / "seed0_closed_loop_short_p4" / "sumo.json", [100.0, 100.0, 100.0])
    (root / "references" / "seed0_closed_loop_short_p4" / "summary.json").write_text("{}")  # not a row

    out = tmp_path / "routes.md"
    assert load_script("lab/ablation_routes").main([str(root), "--out", str(out)]) == 0
    text = out.read_text()
    assert capsys.readouterr().out == text + "\n"  # printed and written
    diffs = [d - c for key in ((0,), (1,)) for d, c in zip(ds[("D", *key)], ds[("C", *key)], strict=True)]
    mean = sum(diffs) / len(diffs)
    sem = (sum((x - mean) ** 2 for x in diffs) / (len(diffs) - 1)) ** 0.5 / len(diffs) ** 0.5
    wins = (sum(d > 0 for d in diffs), sum(d < 0 for d in diffs), sum(d == 0 for d in diffs))
    assert f"| D − C | 6 | {mean:+.1f} ± {sem:.1f} | {wins[0]} | {wins[1]} | {wins[2]} |" in text
    assert "| C | 2 | 6 | 32.5 |" in text and "| sumo | 1 | 3 | 100.0 |" in text
    blocked = next(line for line in text.splitlines() if line.startswith("| row"))
    column = blocked.split(" | ").index("got blocked")
    c_row = next(line for line in text.splitlines() if line.startswith("| C |"))
    assert c_row.split(" | ")[column] == "6"
    assert "| D | 2 | 0.150 | 0.250 |" in text  # slot means over the two seeds


def test_a_folder_without_drives_is_refused(tmp_path: Path, capsys) -> None:
    assert load_script("lab/ablation_routes").main([str(tmp_path)]) == 2
    assert "no driven run" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        load_script("lab/ablation_routes").main([str(tmp_path / "missing")])
