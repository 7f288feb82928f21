"""Tests of ``ipm bench explore`` (diagrams.bench): bad input, the summary, real runs (slow)."""

import json
from pathlib import Path

import pytest

from diagrams import bench, cli

#: A tiny run: one push, small images at a low frame rate, few features.
TINY = [
    "--pushes",
    "1",
    "--width",
    "160",
    "--height",
    "120",
    "--fps",
    "10",
    "--max-features",
    "150",
]


def _main(argv):
    return cli.main(["bench", *argv])


def _expect_error(capsys, argv, words, out_dir):
    status = _main(argv)
    err = capsys.readouterr().err.strip()
    assert status == 2, err
    line = err.splitlines()[-1]
    assert "Traceback" not in err
    for w in words:
        assert w in line, line
    out_dir = Path(out_dir)
    assert not out_dir.exists() or (out_dir.is_dir() and not any(out_dir.iterdir()))
    assert not [p for p in out_dir.parent.iterdir() if p.name.startswith(".")]


def test_unknown_object(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["explore", "--objects", "scissors,teapot", "--out", str(out)]
    _expect_error(capsys, argv, ["--objects", "teapot"], out)


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--workers", "0"], ["--workers"]),
        (["--workers", "-2"], ["--workers"]),
        (["--seeds", "0"], ["--seeds"]),
        (["--first-seed", "-1"], ["--first-seed", "-1"]),
        (["--pushes", "0"], ["--pushes"]),
        (["--fps", "nan"], ["--fps"]),
        (["--connect-timeout", "0"], ["--connect-timeout"]),
    ],
)
def test_bad_options(tmp_path, capsys, extra, words):
    out = tmp_path / "out"
    _expect_error(
        capsys, ["explore", "--objects", "scissors", *extra, "--out", str(out)], words, out
    )


def test_missing_target_is_a_usage_error(tmp_path, capsys):
    status = _main([])
    assert status == 2
    assert "Traceback" not in capsys.readouterr().err


def test_unreachable_scheduler_leaves_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    argv = [
        "explore",
        "--objects",
        "scissors",
        "--scheduler",
        "tcp://127.0.0.1:9",
        "--connect-timeout",
        "1",
        "--out",
        str(out),
    ]
    _expect_error(capsys, argv, ["cannot reach the Dask scheduler"], out)
    assert not out.exists()


def test_unwritable_output_folder(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    argv = ["explore", "--objects", "scissors", "--out", str(blocker / "sub")]
    _expect_error(capsys, argv, ["--out"], tmp_path / "none")
    assert blocker.read_text() == "x"


def _row(obj, seed, *, correct, right, total, axis, point, pushes, wall, error=None):
    return {
        "object": obj,
        "seed": seed,
        "error": error,
        "structure_correct": correct,
        "joints_right": right,
        "joints_total": total,
        "axis_error_deg": axis,
        "point_error_mm": point,
        "pushes_used": pushes,
        "wall_time_s": wall,
        "joints": [
            {"name": "j", "type": "revolute", "discovered_type": "revolute", "axis_error_deg": 1.0}
        ],
        "stop_reason": "push budget of 3 spent",
        "sim_time_s": wall / 4,
        "worst_analysis_s": 2.0,
    }


def test_summary_aggregates_per_object_and_renders_markdown():
    rows = [
        _row("door", 0, correct=True, right=1, total=1, axis=[1.0], point=[2.0], pushes=3, wall=10),
        _row("door", 1, correct=False, right=0, total=1, axis=[], point=[], pushes=5, wall=20),
        _row(
            "lamp",
            0,
            correct=False,
            right=0,
            total=2,
            axis=[3.0, 5.0],
            point=[],
            pushes=4,
            wall=30,
            error="RuntimeError: boom",
        ),
    ]
    door, lamp = bench.summarize(rows)
    assert door["object"] == "door" and door["runs"] == 2 and door["structure_correct"] == 1
    assert (door["joints_right"], door["joints_total"]) == (1, 2)
    assert door["axis_error_deg"] == 1.0 and door["point_error_mm"] == 2.0
    assert door["pushes_used"] == 4.0 and door["wall_time_s"] == 15.0 and door["errors"] == 0
    assert lamp["axis_error_deg"] == 4.0 and lamp["point_error_mm"] is None and lamp["errors"] == 1
    summary = {
        "date": "2026-12-13 05:00 UTC",
        "machine": bench.machine_info(),
        "options": {
            "scheduler": None,
            "workers": 2,
            "seeds": 2,
            "mode": "rgbd",
            "width": 640,
            "height": 480,
            "fps": 30.0,
            "max_features": 500,
            "pushes": 10,
            "stable": 3,
        },
        "wall_time_s": 60.0,
        "objects": [door, lamp],
        "totals": bench.summarize([dict(r, object="all") for r in rows])[0],
        "runs": rows,
    }
    text = bench.summary_markdown(summary)
    assert "2026-12-13 05:00 UTC" in text and summary["machine"]["hostname"] in text
    assert "| door | 1/2 | 1/2 | 1.00 | 2.0 | 4.0 | 15 |" in text
    assert "| lamp | 0/1 (1 failed) | 0/2 | 4.00 | - |" in text
    assert "| **all** | 1/3 | 1/4 |" in text
    assert "error: RuntimeError: boom" in text
    assert "| push budget of 3 spent | 2.0 (0.0) | 10 | 4.0 |" in text  # wall / simulated


def _check_summary(out: Path, objects, seeds: range, *, scheduler=None):
    summary = json.loads((out / "summary.json").read_text())
    assert summary["schema"] == bench.BENCH_SCHEMA and summary["version"] == 1
    assert summary["options"]["scheduler"] == scheduler
    assert [(r["object"], r["seed"]) for r in summary["runs"]] == [
        (o, s) for o in objects for s in seeds
    ]
    for r in summary["runs"]:
        assert r["error"] is None, r["error"]
        assert r["pushes_used"] == 1 and r["interactions"] >= 1  # refusals cost no push
        assert r["joints_total"] >= 1 and 0 <= r["joints_right"] <= r["joints_total"]
        assert r["stage_times_s"]["simulate"] > 0 and r["sim_time_s"] > 0
        assert len(r["log"]) == r["interactions"] and r["log"][-1]["phase"] == "done"
        assert r["log"][-1]["frames"] >= 2
    assert [s["object"] for s in summary["objects"]] == list(objects)
    md = (out / "summary.md").read_text()
    assert md.startswith("# ipm bench explore") and summary["date"] in md
    for o in objects:
        assert f"| {o} |" in md
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "summary.md"]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]
    return summary


@pytest.mark.slow
def test_bench_on_a_dask_local_cluster_on_loopback(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "bench"
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        address = cluster.scheduler_address
        argv = [
            "explore",
            "--objects",
            "scissors",
            "--scheduler",
            address,
            *TINY,
            "--out",
            str(out),
        ]
        status = _main(argv)
    printed = capsys.readouterr()
    assert status == 0, printed.err
    assert "scissors seed 0:" in printed.out  # progress per run
    _check_summary(out, ["scissors"], range(1), scheduler=address)


@pytest.mark.slow
def test_bench_on_a_local_process_pool(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["explore", "--objects", "scissors", "--seeds", "2", "--first-seed", "4"]
    status = _main([*argv, "--workers", "2", *TINY, "--out", str(out)])
    printed = capsys.readouterr()
    assert status == 0, printed.err
    summary = _check_summary(out, ["scissors"], range(4, 6))
    assert summary["options"]["workers"] == 2 and summary["options"]["first_seed"] == 4
    assert "seeds 4..5 per object" in (out / "summary.md").read_text()


def test_default_is_a_process_pool_of_one_worker_per_cpu():
    import argparse
    import os

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["explore", "--objects", "laptop"])
    assert args.workers is None and args.scheduler is None
    bench._check_args(args)
    assert args.workers == (os.cpu_count() or 1)
    assert bench._object_list(None) == bench._object_list(
        [",".join(bench._object_list(None))]
    )  # default: the whole catalog
