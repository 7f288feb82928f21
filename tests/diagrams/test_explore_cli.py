"""Tests of ``ipm explore`` (diagrams.explore): bad input, and one end-to-end run (slow)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from diagrams import cli
from diagrams.explore import parse_pose, prepare_out_dir
from diagrams.report import validate_report

IPM = Path(sys.executable).parent / "ipm"
MODELS = Path(__file__).resolve().parents[2] / "diagrams" / "models" / "objects"


def _expect_error(capsys, argv, words, out_dir):
    status = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert err.splitlines()[-1].startswith("ipm explore: error:"), err
    line = err.splitlines()[-1]
    assert "Traceback" not in err
    for w in words:
        assert w in line, line
    out_dir = Path(out_dir)
    assert not out_dir.exists() or (out_dir.is_dir() and not any(out_dir.iterdir()))
    assert not [p for p in out_dir.parent.iterdir() if p.name.startswith(".")]


def test_unknown_object(tmp_path, capsys):
    out = tmp_path / "out"
    _expect_error(capsys, ["explore", "--object", "teapot", "--out", str(out)], ["teapot"], out)


def test_missing_model_file(tmp_path, capsys):
    out = tmp_path / "out"
    missing = str(tmp_path / "nothing.sdf")
    _expect_error(capsys, ["explore", "--object", missing, "--out", str(out)], ["exist"], out)


def test_model_file_that_does_not_parse(tmp_path, capsys):
    bad = tmp_path / "broken.sdf"
    bad.write_text("<sdf version='1.9'><model name='x'><link name='a'></model>")
    out = tmp_path / "out"
    argv = ["explore", "--object", str(bad), "--out", str(out)]
    _expect_error(capsys, argv, ["parse"], out)


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--object-pose", "0.6,0,0"], ["--object-pose"]),
        (["--object-pose", "a,b,c,d,e,f"], ["--object-pose"]),
        (["--pushes", "0"], ["--pushes"]),
        (["--fps", "-1"], ["--fps"]),
        (["--width", "0"], ["--width"]),
    ],
)
def test_bad_options(tmp_path, capsys, extra, words):
    out = tmp_path / "out"
    argv = ["explore", "--object", "scissors", *extra, "--out", str(out)]
    _expect_error(capsys, argv, words, out)


def test_unwritable_output_folder(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    argv = ["explore", "--object", "scissors", "--out", str(blocker)]
    _expect_error(capsys, argv, ["--out"], tmp_path / "none")
    argv = ["explore", "--object", "scissors", "--out", str(blocker / "sub")]
    _expect_error(capsys, argv, ["--out"], tmp_path / "none")
    assert blocker.read_text() == "x"


@pytest.mark.slow
def test_error_has_no_traceback_from_the_console_script(tmp_path):
    result = subprocess.run(
        [str(IPM), "explore", "--object", "teapot", "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("ipm explore: error:")


def test_parse_pose_and_staging_folder(tmp_path):
    assert parse_pose("0.6, 0, 0, 0, 0, 90") == [0.6, 0.0, 0.0, 0.0, 0.0, 90.0]
    with pytest.raises(ValueError, match="6 finite"):
        parse_pose("1,2,3,4,5,nan")
    out, staging, created = prepare_out_dir(tmp_path / "new")
    assert created and out.is_dir() and staging.parent == tmp_path and staging.is_dir()


@pytest.mark.slow
def test_explore_a_user_model_file_end_to_end(tmp_path, capsys):
    """One push on the shipped hinged lid model file, small camera: every output written."""
    out = tmp_path / "out"
    argv = [
        "explore",
        "--object",
        str(MODELS / "hinged_lid.sdf"),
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
        "--no-replay",
        "--out",
        str(out),
    ]
    status = cli.main(argv)
    printed = capsys.readouterr()
    assert status in (0, 1), printed.err
    assert "interaction 1:" in printed.out  # progress per interaction
    report = json.loads((out / "report.json").read_text())
    validate_report(report)
    assert report["command"] == "explore" and report["frame"] == "world"
    # One push made; commands the controller refused (out of reach) cost no push.
    assert report["pushes_used"] == 1 and len(report["interactions"]) >= 1
    assert report["interactions"][-1]["phase"] in ("done", "rejected")
    last = report["interactions"][-1]
    assert last["moved"] in (True, False) if last["phase"] == "done" else last["moved"] is None
    assert report["ground_truth"] is not None
    assert (out / "interaction_01_before.png").is_file()
    assert not (out / "replay.html").exists()
    if report["model_ok"]:
        assert (out / "model.sdf").is_file()
    assert set(report["files"]) <= {p.name for p in out.iterdir()}
