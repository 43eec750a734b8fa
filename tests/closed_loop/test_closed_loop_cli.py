"""``lfp evaluate`` end to end on short routes: rows, results files, the table, workers."""

from __future__ import annotations

import json

import pytest
import torch

from lfp_lightning.cli import main as lfp_main
from lfp_lightning.closed_loop.cli import main

SHORT = ["--suite", "short", "--traffic", "0"]


def test_evaluate_reference_rows_write_results_and_one_table(tmp_path, capsys):
    out = tmp_path / "results"
    args = ["evaluate", "--agent", "expert", "--agent", "brake", *SHORT, "--routes", "1", "--max-steps", "60"]
    assert lfp_main([*args, "--out", str(out)]) == 0
    for row in ("expert", "brake"):
        doc = json.loads((out / f"{row}.json").read_text())
        record = doc["_checkpoint"]["global_record"]
        assert doc["_checkpoint"]["progress"] == [1, 1] and len(doc["_checkpoint"]["records"]) == 1
        assert set(record["scores"]) == {"score_composed", "score_route", "score_penalty"}
        assert doc["sensors"] == ["gps", "imu", "speed"]
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["agent"]: r for r in summary["rows"]}
    assert set(rows) == {"expert", "brake"}
    assert rows["expert"]["RC"] > rows["brake"]["RC"] == 0.0  # 60 steps: the expert moved, the braker did not
    table = (out / "table.md").read_text()
    assert table.count("| expert |") == 1 and table.count("| brake |") == 1
    assert "| expert |" in capsys.readouterr().out


def test_two_workers_give_the_same_scores_as_one(tmp_path):
    common = ["--agent", "expert", "--agent", "sumo", *SHORT, "--routes", "2", "--max-steps", "80"]
    assert main([*common, "--out", str(tmp_path / "one")]) == 0
    assert main([*common, "--workers", "2", "--out", str(tmp_path / "two")]) == 0
    for row in ("expert", "sumo"):
        one, two = (json.loads((tmp_path / d / f"{row}.json").read_text()) for d in ("one", "two"))
        strip = [({k: v for k, v in r["meta"].items() if "duration_system" not in k and "per_second" not in k},
                  r["scores"], r["infractions"]) for r in one["_checkpoint"]["records"]]  # fmt: skip
        again = [({k: v for k, v in r["meta"].items() if "duration_system" not in k and "per_second" not in k},
                  r["scores"], r["infractions"]) for r in two["_checkpoint"]["records"]]  # fmt: skip
        assert strip == again


def test_evaluate_rejects_bad_arguments(tmp_path, capsys):
    assert main(["--suite", "medium", "--agent", "expert", "--out", str(tmp_path / "x")]) == 2
    assert "--suite" in capsys.readouterr().err
    assert main(["--suite", "short", "--out", str(tmp_path / "x")]) == 2  # no row
    assert "no agent" in capsys.readouterr().err
    assert main(["--suite", "short", "--agent", "lfp", "--out", str(tmp_path / "x")]) == 2  # lfp without a checkpoint
    assert main(["--suite", "xml:routes.xml", "--agent", "expert", "--out", str(tmp_path / "x")]) == 2
    assert "needs --net" in capsys.readouterr().err
    assert main(["--suite", "short", "--ckpt", str(tmp_path / "missing.ckpt"), "--out", str(tmp_path / "x")]) == 2
    assert "does not exist" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt.ckpt"
    corrupt.write_bytes(b"not a checkpoint")
    assert main(["--suite", "short", "--ckpt", str(corrupt), "--out", str(tmp_path / "x")]) == 2
    assert "not a readable LFPModule checkpoint" in capsys.readouterr().err
    assert main(["--suite", "short", "--agent", "expert", "--workers", "0", "--out", str(tmp_path / "x")]) == 2
    assert "--workers" in capsys.readouterr().err
    assert main(["--suite", "short", "--agent", "expert", "--out", str(tmp_path / "x.json")]) == 2
    assert "results folder" in capsys.readouterr().err
    assert main(["--suite", "short", "--untrained", "D", "--perception-period", "0", "--out", str(tmp_path / "x")]) == 2
    assert "perception_period must be >= 1" in capsys.readouterr().err


def test_an_untrained_lfp_row_drives_with_cameras_and_lidar(tmp_path):
    out = tmp_path / "results"
    assert main(["--untrained", "D", *SHORT, "--routes", "1", "--max-steps", "4", "--out", str(out)]) == 0
    doc = json.loads((out / "untrained-D.json").read_text())
    assert doc["_checkpoint"]["records"][0]["meta"]["steps"] == 4
    assert {"rgb_front", "rgb_rear", "lidar", "gps"} <= set(doc["sensors"])


def test_perception_period_is_part_of_the_row_and_resume_tells_rows_apart(tmp_path, capsys):
    out = tmp_path / "results"
    common = ["--untrained", "D", *SHORT, "--routes", "1", "--max-steps", "6", "--out", str(out)]
    assert main(common) == 0
    row = json.loads((out / "setup.json").read_text())["rows"]["untrained-D"]
    assert "perception_period" not in row  # period 1 is recorded as before the option existed
    capsys.readouterr()
    assert main([*common, "--perception-period", "3", "--resume"]) == 0
    assert "resuming" not in capsys.readouterr().out  # another row: driven again, not kept
    row = json.loads((out / "setup.json").read_text())["rows"]["untrained-D"]
    assert row["perception_period"] == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rows"][0]["description"].endswith("network every 3 steps")
    assert json.loads((out / "untrained-D.json").read_text())["_checkpoint"]["records"][0]["meta"]["steps"] == 6


def test_record_writes_one_video_per_row_and_route(tmp_path):
    import av

    videos = tmp_path / "videos"
    args = ["--agent", "expert", *SHORT, "--routes", "1", "--max-steps", "12", "--record", str(videos)]
    assert main([*args, "--out", str(tmp_path / "results")]) == 0
    files = sorted(videos.rglob("*"))
    assert [f.relative_to(videos).parts[0] for f in files if f.is_file()] == ["expert"]
    (video,) = [f for f in files if f.is_file()]
    assert video.suffix == ".mp4" and not video.name.startswith(".")
    with av.open(str(video)) as container:
        frames = [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]
    assert len(frames) == 12
    height, width, _ = frames[0].shape
    assert width > height  # front camera beside the square BEV


def test_resume_keeps_scored_routes_and_drives_the_rest(tmp_path, capsys):
    out = tmp_path / "results"
    common = ["--agent", "expert", *SHORT, "--max-steps", "30", "--out", str(out)]
    assert main([*common, "--routes", "1"]) == 0
    first = json.loads((out / "expert.json").read_text())["_checkpoint"]["records"]
    first_wall = json.loads((out / "summary.json").read_text())["wall_s"]
    capsys.readouterr()
    assert main([*common, "--routes", "2", "--resume"]) == 0
    assert "resuming: 1 route(s)" in capsys.readouterr().out
    second_wall = json.loads((out / "summary.json").read_text())["wall_s"]
    assert second_wall > first_wall  # both runs' wall time
    assert main([*common, "--routes", "2", "--resume"]) == 0  # nothing left to drive
    assert json.loads((out / "summary.json").read_text())["wall_s"] >= second_wall  # not reset to this run's second
    records = json.loads((out / "expert.json").read_text())["_checkpoint"]["records"]
    assert [r["route_id"] for r in records] == ["short_00", "short_01"]
    assert records[0] == first[0]  # kept as it was (its wall time too), not driven again
    assert main([*common, "--routes", "2", "--resume", "--traffic", "5"]) == 2  # another setup: refused


def test_a_resumed_folder_tables_every_row_driven_in_it(tmp_path, capsys):
    """Rows added by a later ``--resume`` run land beside the earlier rows in ``table.md`` and ``summary.json``,
    without driving those again; a row that did not score every route asked for is left out."""
    out = tmp_path / "results"
    common = [*SHORT, "--max-steps", "8", "--out", str(out)]
    assert main(["--agent", "brake", *common, "--routes", "1"]) == 0
    assert main(["--agent", "expert", *common, "--routes", "2", "--resume"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [r["agent"] for r in summary["rows"]] == ["expert"]  # brake scored 1 of the 2 routes asked for
    capsys.readouterr()
    assert main(["--agent", "expert", *common, "--routes", "1", "--resume"]) == 0
    assert "resuming: 1 route(s)" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert [r["agent"] for r in summary["rows"]] == ["brake", "expert"] and summary["rows"][0]["routes"] == 1
    assert summary["rows"][0]["description"] and "| brake |" in (out / "table.md").read_text()
    assert main(["--agent", "expert", *common, "--routes", "1"]) == 0  # without --resume: this run's rows only
    assert [r["agent"] for r in json.loads((out / "summary.json").read_text())["rows"]] == ["expert"]


def test_checkpoint_paths_with_equal_signs_are_taken_whole(tmp_path):
    from lfp_lightning.closed_loop.runner.evaluation import AgentSpec

    lightning_name = tmp_path / "checkpoints" / "epoch=5-step=138.ckpt"  # how ModelCheckpoint names its files
    lightning_name.parent.mkdir()
    lightning_name.write_bytes(b"")
    row = AgentSpec.from_checkpoint(str(lightning_name))
    assert row.checkpoint == str(lightning_name) and row.name == "lfp-epoch-5-step-138"
    named = AgentSpec.from_checkpoint(f"D={lightning_name}")
    assert named.name == "D" and named.checkpoint == str(lightning_name)


def test_a_constant_prior_row_is_driven_like_a_network(tmp_path, capsys):
    from lfp_lightning.closed_loop.runner.evaluation import AgentSpec
    from lfp_lightning.training.baseline import ConstantPrior
    from synthetic import tiny_rig, write_dataset

    write_dataset(tmp_path / "d", rig=tiny_rig(), n_lanes=4, n_points=8, frames=3, towns=("a",))
    prior_file = tmp_path / "prior.npz"
    ConstantPrior.fit(tmp_path / "d", ["route_0000"]).save(prior_file)
    out = tmp_path / "results"
    args = ["--prior", f"const={prior_file}", *SHORT, "--routes", "1", "--max-steps", "8", "--out", str(out)]
    assert main([*args, "--perception-period", "2"]) == 0
    row = json.loads((out / "setup.json").read_text())["rows"]["const"]
    assert (row["kind"], row["checkpoint"], row["perception_period"]) == ("prior", str(prior_file), 2)
    doc = json.loads((out / "const.json").read_text())
    assert doc["_checkpoint"]["records"][0]["meta"]["steps"] == 8
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rows"][0]["description"] == f"constant per-slot prior {prior_file}, network every 2 steps"
    assert AgentSpec.from_checkpoint(str(prior_file), kind="prior").name == "prior-prior"

    with pytest.raises(ValueError, match=r"a prior row needs the prior's \.npz file"):
        AgentSpec("p", "prior")
    with pytest.raises(ValueError, match="does not exist"):
        AgentSpec("p", "prior", checkpoint=str(tmp_path / "missing.npz"))
    with pytest.raises(ValueError, match="1 for a reference row"):
        AgentSpec("sumo", "sumo", perception_period=2)
    capsys.readouterr()
    assert main(["--prior", str(tmp_path / "d" / "dataset.json"), *SHORT, "--routes", "1", "--out", str(out)]) == 2
    assert "not a constant-prior file" in capsys.readouterr().err  # a bad file is named before any route is driven


def test_occupancy_threshold_is_part_of_an_lfp_row_and_reaches_its_interpreter(tmp_path, capsys, monkeypatch):
    from lfp_lightning.closed_loop.runner import evaluation
    from lfp_lightning.closed_loop.runner.evaluation import AgentSpec
    from lfp_lightning.closed_loop.runner.report import _row_record
    from lfp_lightning.data.rig import SensorRig

    checkpoint = tmp_path / "m.ckpt"
    checkpoint.write_bytes(b"")
    default = AgentSpec.from_checkpoint(f"v3={checkpoint}")
    assert "occupancy_threshold" not in _row_record(default)  # 0.5 is recorded as before the option existed
    strict = AgentSpec.from_checkpoint(f"v3={checkpoint}", occupancy_threshold=0.9)
    assert _row_record(strict)["occupancy_threshold"] == 0.9 and strict != default  # resume tells them apart
    assert strict.description == f"LFP {checkpoint}, stops for occupancy > 0.9"
    monkeypatch.setattr(evaluation, "_network", lambda spec: torch.nn.Identity())
    assert strict.make_agent(SensorRig.default()).interpreter.occupancy_threshold == 0.9
    with pytest.raises(ValueError, match=r"0\.5 for the others"):
        AgentSpec("sumo", "sumo", occupancy_threshold=0.9)
    with pytest.raises(ValueError, match=r"probability in \(0, 1\)"):
        AgentSpec.from_checkpoint(str(checkpoint), occupancy_threshold=1.0)
    args = ["--ckpt", str(checkpoint), *SHORT, "--occupancy-threshold", "1.2", "--out", str(tmp_path / "x")]
    assert main(args) == 2
    assert "--occupancy-threshold: a probability in (0, 1), got 1.2" in capsys.readouterr().err
