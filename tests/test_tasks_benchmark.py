"""The manipulation-task benchmark's bookkeeping: trials written as JSON lines by separate
processes are merged into one table (no simulation here)."""

import dataclasses
import json

import pytest

from benchmarks import tasks


def _trial(task, seed, planner, success, error):
    return tasks.Trial(
        task=task,
        seed=seed,
        planner=planner,
        outcome="reached" if success else "budget spent",
        success=success,
        error=error,
        pushes=3,
        wall_s=100.0,
        overshoot=0.0,
        joint_type=tasks._kind(task),
    )


def test_summarize_merges_jsonl_files(tmp_path, capsys):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    tasks._append(a, _trial("office_door", 0, "mpc", True, 0.01))
    tasks._append(a, _trial("office_door", 1, "mpc", False, 0.2))
    tasks._append(b, _trial("drawers", 0, "mpc", True, 0.004))
    tasks._append(None, _trial("drawers", 1, "mpc", True, 0.0))  # no file: nothing written
    assert len(a.read_text().splitlines()) == 2
    assert json.loads(b.read_text())["task"] == "drawers"
    assert tasks.main(["--summarize", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if "mpc" in line}
    assert rows["office_door"][2:4] == ["2", "1/2"]
    assert rows["drawers"][2:4] == ["1", "1/1"]
    assert "4.0 mm" in out  # prismatic errors in mm


def test_summarize_names_an_unreadable_file(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        tasks.main(["--summarize", str(tmp_path / "missing.jsonl")])
    assert e.value.code != 0
    assert "missing.jsonl" in capsys.readouterr().err


def test_trial_round_trips_through_json():
    t = _trial("scissors", 3, "diagram", True, 0.013)
    assert tasks.Trial(**json.loads(json.dumps(dataclasses.asdict(t)))) == t


def test_a_line_written_before_discovery_pushes_were_counted_still_loads():
    line = dataclasses.asdict(_trial("pliers", 3, "mpc", True, 0.01))
    del line["discovery_pushes"]
    assert tasks.Trial(**line).discovery_pushes == 0
    assert "outside range" in tasks.NOT_RUN and "reached" not in tasks.NOT_RUN
