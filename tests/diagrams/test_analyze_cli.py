"""Tests of ``ipm analyze`` (diagrams.analyze): npz and video input, errors, round trip."""

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from diagrams import cli
from diagrams.analyze import load_tracks_npz, save_tracks_npz
from diagrams.report import validate_report
from perception import synthetic


def _door_tracks(seed=0, features=60):
    rng = np.random.default_rng(seed)
    scene = synthetic.door_scene(rng, features_per_body=features)
    motion = synthetic.random_motion(scene, rng, num_frames=30)
    seq = synthetic.generate(
        scene,
        motion,
        synthetic.default_camera(width=320, height=240),
        rng,
        noise_px=0.3,
        depth_noise_m=0.0005,
        with_first_image=True,
    )
    return seq


def _write_npz(path, tracks, **override):
    data = {
        "uv": np.where(tracks.valid[:, :, None], tracks.uv, np.nan),
        "K": np.asarray(tracks.K),
        "image_size": np.asarray(tracks.image_size, np.int64),
        "xyz": np.asarray(tracks.xyz),
        "t": np.asarray(tracks.t),
        "colors": np.asarray(tracks.colors[:, 0]),
        "image": np.asarray(tracks.first_image),
    }
    for k, v in override.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    np.savez(path, **data)
    return path


@pytest.fixture(scope="module")
def door():
    return _door_tracks()


def _expect_error(capsys, argv, words, out_dir=None):
    status = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert len(err.splitlines()) == 1, err
    assert err.startswith("ipm analyze: error:"), err
    assert "Traceback" not in err
    for w in words:
        assert w in err, err
    if out_dir is not None:
        assert not Path(out_dir).exists() or not any(Path(out_dir).iterdir())
        # no staging folder left beside it either
        assert not [p for p in Path(out_dir).parent.iterdir() if p.name.startswith(".")]


def test_analyze_tracks_finds_the_door_hinge(tmp_path, door, capsys):
    npz = _write_npz(tmp_path / "door.npz", door.tracks)
    out = tmp_path / "out"
    assert cli.main(["analyze", "--tracks", str(npz), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "revolute" in printed  # the confidence table
    report = json.loads((out / "report.json").read_text())
    validate_report(report)
    assert report["command"] == "analyze" and report["frame"] == "camera"
    assert report["mode"] == "rgbd"
    assert len(report["features"]) == door.tracks.num_features
    revolute = [j for j in report["joints"] if j["type"] == "revolute"]
    assert len(revolute) == 1
    truth = door.joints[0]
    cos = abs(np.dot(revolute[0]["axis"], truth.axis_C))
    assert np.degrees(np.arccos(min(1.0, cos))) < 5.0
    assert (out / "model.sdf").is_file()
    assert (out / "interaction_01_after.png").is_file()
    # Discarded features are -1, the rest carry body ids of the report's bodies.
    ids = {b["id"] for b in report["bodies"]}
    assert {f["body"] for f in report["features"]} <= ids | {-1}


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ({"uv": None}, ["missing key 'uv'"]),
        ({"K": None}, ["missing key 'K'"]),
        ({"image_size": None}, ["missing key 'image_size'"]),
        ({"uv": np.zeros((5, 4, 3))}, ["'uv'", "shape"]),
        ({"uv": np.zeros((5, 4, 2), dtype="U1")}, ["'uv'", "dtype"]),
        ({"xyz": np.zeros((2, 2, 3))}, ["'xyz'", "shape"]),
        ({"K": np.eye(2)}, ["'K'"]),
        ({"K": np.diag([-1.0, 1.0, 1.0])}, ["'K'", "positive"]),
        ({"image_size": np.array([320.0, 240.0])}, ["'image_size'"]),
        ({"colors": np.zeros((3, 3), np.uint8)}, ["'colors'"]),
        ({"image": np.zeros((10, 10, 3), np.uint8)}, ["'image'"]),
        ({"t": np.zeros(3)}, ["'t'"]),
    ],
)
def test_bad_npz_is_one_line_exit_2(tmp_path, door, capsys, override, words):
    npz = _write_npz(tmp_path / "bad.npz", door.tracks, **override)
    out = tmp_path / "out"
    _expect_error(capsys, ["analyze", "--tracks", str(npz), "--out", str(out)], words, out)


def test_not_an_npz_and_missing_file(tmp_path, capsys):
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    _expect_error(capsys, ["analyze", "--tracks", str(junk), "--out", str(tmp_path / "o")], ["npz"])
    missing = tmp_path / "none.npz"
    _expect_error(
        capsys, ["analyze", "--tracks", str(missing), "--out", str(tmp_path / "o")], ["exist"]
    )


def test_rgbd_mode_without_depth_is_refused(tmp_path, door, capsys):
    npz = _write_npz(tmp_path / "mono.npz", door.tracks, xyz=None)
    argv = ["analyze", "--tracks", str(npz), "--mode", "rgbd", "--out", str(tmp_path / "o")]
    _expect_error(capsys, argv, ["xyz"], tmp_path / "o")


def test_unwritable_output_folder(tmp_path, door, capsys):
    npz = _write_npz(tmp_path / "door.npz", door.tracks)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    _expect_error(capsys, ["analyze", "--tracks", str(npz), "--out", str(blocker)], ["--out"])
    if os.geteuid() != 0:  # root can write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            _expect_error(
                capsys, ["analyze", "--tracks", str(npz), "--out", str(ro / "x")], ["--out"]
            )
        finally:
            ro.chmod(0o700)
    else:
        _expect_error(
            capsys,
            ["analyze", "--tracks", str(npz), "--out", str(blocker / "sub")],
            ["--out"],
        )


def _write_video(path, frames=12, size=(160, 120)):
    """Two textured squares: one still, one sliding right; returns the path or None."""
    rng = np.random.default_rng(3)
    tex = rng.integers(0, 255, (40, 40, 3), dtype=np.uint8)
    tex = cv2.resize(cv2.resize(tex, (10, 10)), (40, 40), interpolation=cv2.INTER_NEAREST)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, size)
    if not writer.isOpened():
        return None
    for k in range(frames):
        img = np.full((size[1], size[0], 3), 90, np.uint8)
        img[20:60, 15:55] = tex
        x = 90 + 2 * k
        img[60:100, x - 20 : x + 20] = tex[::-1]
        writer.write(img)
    writer.release()
    return path


def test_video_round_trip_through_npz(tmp_path, capsys):
    video = _write_video(tmp_path / "clip.avi")
    if video is None:
        pytest.skip("this OpenCV build cannot write MJPG video")
    out1 = tmp_path / "v"
    argv = ["analyze", "--video", str(video), "--fx", "150", "--fy", "150", "--cx", "80"]
    status = cli.main([*argv, "--cy", "60", "--out", str(out1)])
    assert status in (0, 1), capsys.readouterr().err
    first = json.loads((out1 / "report.json").read_text())
    validate_report(first)
    assert first["mode"] == "monocular"
    tracks = load_tracks_npz(out1 / "tracks.npz")
    assert tracks.num_frames == 12 and tracks.num_features > 10
    assert np.allclose(tracks.K, [[150, 0, 80], [0, 150, 60], [0, 0, 1]])
    out2 = tmp_path / "t"
    cli.main(["analyze", "--tracks", str(out1 / "tracks.npz"), "--out", str(out2)])
    second = json.loads((out2 / "report.json").read_text())
    for key in ("bodies", "joints", "features", "model_ok", "message", "mode"):
        assert second[key] == first[key], key


def test_video_errors(tmp_path, capsys):
    out = tmp_path / "o"
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"\x00" * 100)
    k = ["--fx", "100", "--fy", "100", "--cx", "50", "--cy", "50"]
    _expect_error(capsys, ["analyze", "--video", str(bad), *k, "--out", str(out)], ["video"], out)
    one = _write_video(tmp_path / "one.avi", frames=1)
    if one is not None:
        _expect_error(capsys, ["analyze", "--video", str(one), *k, "--out", str(out)], ["2"], out)
    video = str(tmp_path / "clip.avi")
    _expect_error(capsys, ["analyze", "--video", video, "--out", str(out)], ["--fx"], out)
    bad_k = ["--fx", "100", "--fy", "0", "--cx", "50", "--cy", "50"]
    _expect_error(
        capsys, ["analyze", "--video", video, *bad_k, "--out", str(out)], ["--fy", "positive"]
    )


def test_save_and_load_tracks_are_inverse(tmp_path, door):
    path = save_tracks_npz(tmp_path / "t.npz", door.tracks)
    back = load_tracks_npz(path)
    assert np.array_equal(back.valid, door.tracks.valid)
    assert np.allclose(back.uv[back.valid], door.tracks.uv[door.tracks.valid])
    assert np.allclose(back.xyz[back.valid], door.tracks.xyz[door.tracks.valid], equal_nan=True)
    assert np.array_equal(back.first_image, door.tracks.first_image)
    assert np.allclose(back.t, door.tracks.t)
