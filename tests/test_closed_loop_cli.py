"""``lfp evaluate`` end to end on one short route."""

from __future__ import annotations

import json

from lfp_lightning.cli import main as lfp_main
from lfp_lightning.closed_loop.cli import main


def test_evaluate_expert_writes_a_leaderboard_results_file(tmp_path, capsys):
    out = tmp_path / "results.json"
    args = ["evaluate", "--agent", "expert", "--suite", "short", "--routes", "1", "--traffic", "0", "--out", str(out)]
    rc = lfp_main(args)
    assert rc == 0
    doc = json.loads(out.read_text())
    record = doc["_checkpoint"]["global_record"]
    assert doc["_checkpoint"]["progress"] == [1, 1] and len(doc["_checkpoint"]["records"]) == 1
    assert set(record["scores"]) == {"score_composed", "score_route", "score_penalty"}
    assert doc["sensors"] == ["gps", "imu", "speed"]
    assert "DS" in capsys.readouterr().out


def test_evaluate_rejects_bad_arguments(tmp_path, capsys):
    assert main(["--suite", "medium", "--agent", "expert", "--out", str(tmp_path / "x.json")]) == 2
    assert "--suite" in capsys.readouterr().err
    assert main(["--suite", "short", "--out", str(tmp_path / "x.json")]) == 2  # lfp agent without a checkpoint
    assert main(["--suite", "xml:routes.xml", "--agent", "expert", "--out", str(tmp_path / "x.json")]) == 2
