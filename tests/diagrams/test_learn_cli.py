"""ipm learn: a tiny experiment writes its CSV, summary and plot; bad input is one line."""

import json
import subprocess
import sys

import pytest

from diagrams.cli import main
from diagrams.learn import summarize


def test_tiny_learning_experiment(tmp_path, capsys):
    out = tmp_path / "learn"
    code = main(
        [
            "learn",
            "--structure",
            "rp",
            "--trials",
            "2",
            "--runs",
            "1",
            "--max-pushes",
            "8",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["RP"]) == {"learned", "random"}
    for s in summary["RP"].values():
        assert s["runs"] == 1 and s["trials"] == 2
        assert 0 <= s["first_trial_mean_pushes"] <= 8
    rows = (out / "trials.csv").read_text().splitlines()
    assert rows[0].startswith("structure,planner,run,trial,pushes,solved")
    assert len(rows) == 1 + 2 * 2
    assert (out / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"
    assert "learned" in capsys.readouterr().out


def test_summary_statistics():
    rows = [
        {
            "structure": "R",
            "planner": "random",
            "run": r,
            "trial": t,
            "pushes": p,
            "solved": True,
            "wall_time_s": 1.0,
        }
        for r, ps in enumerate([[10, 8, 6], [12, 8, 4]])
        for t, p in enumerate(ps)
    ]
    s = summarize(rows)["R"]["random"]
    assert s["first_trial_mean_pushes"] == 11.0
    assert s["last10_mean_pushes"] == (10 + 8 + 6 + 12 + 8 + 4) / 6
    assert s["curve_mean"] == [11.0, 8.0, 5.0]


def test_bad_input_is_one_line_exit_2(tmp_path):
    def ipm(*args):
        return subprocess.run(
            [sys.executable, "-m", "diagrams.cli", *args], capture_output=True, text=True
        )

    r = ipm("learn", "--structure", "RXR", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "R and P letters" in r.stderr and "Traceback" not in r.stderr
    r = ipm("learn", "--structure", "RP", "--trials", "0", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "positive integer" in r.stderr
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = ipm(
        "learn", "--structure", "RP", "--trials", "1", "--runs", "1", "--out", str(blocker / "sub")
    )
    assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_planners_option(tmp_path):
    out = tmp_path / "learn"
    args = ["learn", "--structure", "r", "--trials", "1", "--runs", "1", "--max-pushes", "4"]
    assert main([*args, "--planners", "random", "--push-background", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["R"]) == {"random"}
    assert summary["_meta"]["planners"] == ["random"]
    assert summary["_meta"]["push_background"] is True

    def ipm(*extra):
        return subprocess.run(
            [sys.executable, "-m", "diagrams.cli", *args, *extra, "--out", str(tmp_path / "x")],
            capture_output=True,
            text=True,
        )

    r = ipm("--planners", "learned,greedy")
    assert r.returncode == 2 and "comma-separated" in r.stderr and "Traceback" not in r.stderr
    r = ipm("--planners", "transfer")
    assert r.returncode == 2 and "needs --transfer-from" in r.stderr


def test_perception_option(tmp_path, monkeypatch):
    import diagrams.planar_learning as pl
    from diagrams.learn import learning_run

    seen = []
    real = pl.PlanarChainEnvironment.__init__

    def spy(self, spec, *, config):
        seen.append(config.incremental)
        real(self, spec, config=config)

    monkeypatch.setattr(pl.PlanarChainEnvironment, "__init__", spy)
    rows = learning_run("R", "random", 0, 0, 1, 3, perception="incremental")
    assert len(rows) == 1 and seen == [True]
    learning_run("R", "transfer", 0, 0, 1, 3, ("R",), 1)
    assert seen[1:] == [False, False]  # the default: whole-trial analysis, sources too
    with pytest.raises(ValueError, match="perception"):
        learning_run("R", "random", 0, 0, 1, 3, perception="psychic")
    out = tmp_path / "learn"
    args = ["learn", "--structure", "r", "--trials", "1", "--runs", "1", "--max-pushes", "3"]
    assert main([*args, "--perception", "incremental", "--out", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["_meta"]["perception"] == "incremental"
