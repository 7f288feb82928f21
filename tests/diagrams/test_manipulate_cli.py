"""Tests of ``ipm manipulate`` (diagrams.manipulate): bad input before any simulation, the
model-based re-perception on synthetic tracks, and a short closed loop in the station (slow).
"""

import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from diagrams import cli
from diagrams.interactive_perception import ExploreConfig
from diagrams.manipulate import (
    ReperceptionConfig,
    label_features,
    load_target_model,
    observe_change,
    run_closed_loop,
)
from perception.evidence import FeatureTracks

DOOR_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="door">
  <link name="body_0">
    <collision name="post"><pose>0.5 0.2 0.1 0 0 0</pose>
      <geometry><box><size>0.02 0.02 0.2</size></box></geometry></collision>
  </link>
  {fix}
  <link name="body_1">
    <inertial><mass>1</mass></inertial>
    <collision name="leaf"><pose>0.66 0.2 0.085 0 0 0</pose>
      <geometry><box><size>0.3 0.02 0.15</size></box></geometry></collision>
  </link>
  <joint name="{joint}" type="revolute"><parent>body_0</parent><child>body_1</child>
    <pose relative_to="body_1">0.5 0.2 0 0 0 0</pose>
    <axis><xyz>0 0 1</xyz><limit><lower>{lower}</lower><upper>{upper}</upper></limit></axis>
  </joint>
</model></sdf>
"""

UPPER = math.radians(100.0) + 0.1  # the observed range [0, 100] deg plus the margin
FIX = '<joint name="fix" type="fixed"><parent>world</parent><child>body_0</child></joint>'

DRAWER_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="drawer">
  <link name="body_0">
    <collision name="cabinet"><pose>0.8 0 0.06 0 0 0</pose>
      <geometry><box><size>0.3 0.3 0.12</size></box></geometry></collision>
  </link>
  <joint name="fix" type="fixed"><parent>world</parent><child>body_0</child></joint>
  <link name="body_2">
    <inertial><mass>1</mass></inertial>
    <collision name="box"><pose>0.55 0 0.05 0 0 0</pose>
      <geometry><box><size>0.1 0.25 0.08</size></box></geometry></collision>
  </link>
  <joint name="joint_0_2" type="prismatic"><parent>body_0</parent><child>body_2</child>
    <axis><xyz>-1 0 0</xyz><limit><lower>-0.01</lower><upper>0.21</upper></limit></axis>
  </joint>
</model></sdf>
"""


def _write(tmp_path, text, name="model.sdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _door_file(tmp_path, joint="joint_0_1", lower=-0.1, upper=UPPER, fix=FIX) -> Path:
    text = DOOR_SDF.format(joint=joint, lower=lower, upper=upper, fix=fix)
    return _write(tmp_path, text)


# --------------------------------------------------------------------------- bad input


def _expect_error(capsys, argv, words, out_dir):
    status = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert status == 2, err
    line = err.splitlines()[-1]
    assert line.startswith("ipm manipulate: error:"), err
    assert "Traceback" not in err
    for w in words:
        assert w in line, line
    out_dir = Path(out_dir)
    assert not out_dir.exists() or (out_dir.is_dir() and not any(out_dir.iterdir()))
    assert not [p for p in out_dir.parent.iterdir() if p.name.startswith(".")]


def _argv(out, *extra, target="45deg", obj="office_door"):
    return ["manipulate", "--object", obj, f"--target={target}", *extra, "--out", str(out)]


def test_unknown_object(tmp_path, capsys):
    out = tmp_path / "out"
    _expect_error(capsys, _argv(out, obj="teapot"), ["teapot"], out)


def test_missing_model_file(tmp_path, capsys):
    out = tmp_path / "out"
    argv = _argv(out, "--model", str(tmp_path / "none.sdf"))
    _expect_error(capsys, argv, ["--model", "does not exist"], out)


def test_model_file_that_does_not_parse(tmp_path, capsys):
    bad = _write(tmp_path, "<sdf version='1.9'><model name='x'><link name='a'></model>")
    out = tmp_path / "out"
    _expect_error(capsys, _argv(out, "--model", str(bad)), ["--model", "parse"], out)


def test_model_without_a_movable_joint(tmp_path, capsys):
    text = '<?xml version="1.0"?><sdf version="1.9"><model name="m"><link name="a"/></model></sdf>'
    path = _write(tmp_path, text)
    out = tmp_path / "out"
    _expect_error(capsys, _argv(out, "--model", str(path)), ["--model", "no revolute"], out)


def test_target_for_a_joint_the_model_lacks_lists_its_joints(tmp_path, capsys):
    model = _door_file(tmp_path)
    out = tmp_path / "out"
    argv = _argv(out, "--model", str(model), target="hinge=30deg")
    _expect_error(capsys, argv, ["--target", "'hinge'", "joint_0_1"], out)


def test_target_outside_the_observed_range_is_refused_with_the_range(tmp_path, capsys):
    model = _door_file(tmp_path)  # limits = observed [0, 100] deg plus the 0.1 rad margin
    out = tmp_path / "out"
    argv = _argv(out, "--model", str(model), target="joint_0_1=102deg")
    _expect_error(capsys, argv, ["--target", "outside the observed range", "100.00 deg"], out)
    argv = _argv(out, "--model", str(model), target="-3deg")
    _expect_error(capsys, argv, ["outside the observed range", "0.00 deg"], out)


@pytest.mark.parametrize(
    ("target", "words"),
    [
        ("45furlongs", ["--target", "unknown unit", "furlongs"]),
        ("door=abc", ["--target", "cannot parse"]),
        ("", ["--target"]),
    ],
)
def test_unparseable_targets_fail_before_exploring(tmp_path, capsys, target, words):
    out = tmp_path / "out"
    _expect_error(capsys, _argv(out, target=target), words, out)


def test_unit_of_the_wrong_kind_for_the_joint(tmp_path, capsys):
    model = _door_file(tmp_path)
    out = tmp_path / "out"
    argv = _argv(out, "--model", str(model), target="10cm")
    _expect_error(capsys, argv, ["--target", "revolute", "deg or rad"], out)


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--pushes", "0"], ["--pushes"]),
        (["--explore-pushes", "0"], ["--explore-pushes"]),
        (["--width", "0"], ["--width"]),
        (["--fps", "-2"], ["--fps"]),
        (["--seed", "-1"], ["--seed"]),
        (["--object-pose", "1,2"], ["--object-pose"]),
    ],
)
def test_bad_options(tmp_path, capsys, extra, words):
    out = tmp_path / "out"
    _expect_error(capsys, _argv(out, *extra), words, out)


def test_unwritable_output_folder(tmp_path, capsys):
    model = _door_file(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    argv = ["manipulate", "--object", "office_door", "--model", str(model)]
    argv += ["--target", "30deg", "--out", str(blocker)]
    _expect_error(capsys, argv, ["--out"], tmp_path / "none")
    assert blocker.read_text() == "x"


class _Built(Exception):
    pass


@pytest.mark.parametrize("flag, park", [([], True), (["--no-park"], False)])
def test_the_arm_parks_after_each_push_unless_told_not_to(tmp_path, monkeypatch, flag, park):
    import diagrams.interactive_perception as ip

    seen = {}

    def build(scenario, *, config=None, planner=None, meshcat=None):
        seen["park"] = config.park
        raise _Built

    monkeypatch.setattr(ip, "build_interactive_perception", build)
    with pytest.raises(_Built):
        cli.main(_argv(tmp_path / "out", *flag))
    assert seen["park"] is park


def test_observed_ranges_of_a_discovered_model_file(tmp_path):
    model = load_target_model(_door_file(tmp_path))
    j = model.joints["joint_0_1"]
    assert j.lower == pytest.approx(0.0) and j.upper == pytest.approx(math.radians(100.0))
    assert j.parent == "body_0" and j.child == "body_1"
    other = load_target_model(_door_file(tmp_path, joint="hinge", lower=-0.1, upper=1.0))
    assert other.joints["hinge"].lower == pytest.approx(-0.1)  # not a discovered name: as is


# --------------------------------------------------------------------------- re-perception


def _camera():
    """A camera 0.8 m from the scene looking at it (world -> camera frame transform)."""
    eye = np.array([0.6, -0.8, 0.75])
    at = np.array([0.6, 0.0, 0.05])
    z = (at - eye) / np.linalg.norm(at - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.stack([x, y, z], axis=1)
    X_WC[:3, 3] = eye
    return X_WC


def _tracks(p0_W, p1_W, X_WC, lost=None):
    """Two-frame tracks (with a middle frame) of world points, as the tracker gives them."""
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    X_CW = np.linalg.inv(X_WC)
    frames = [p0_W, 0.5 * (p0_W + p1_W), p1_W]
    xyz = np.stack([p @ X_CW[:3, :3].T + X_CW[:3, 3] for p in frames], axis=1)
    uv = xyz[..., :2] / xyz[..., 2:] * 500.0 + np.array([320.0, 240.0])
    valid = np.ones(xyz.shape[:2], dtype=bool)
    if lost is not None:
        valid[lost, -1] = False
        uv[lost, -1] = np.nan
        xyz[lost, -1] = np.nan
    n = len(p0_W)
    return FeatureTracks(
        ids=np.arange(n),
        uv=uv,
        valid=valid,
        colors=np.zeros((n, 3), np.uint8),
        t=np.array([0.0, 1.0, 2.0]),
        K=K,
        image_size=(640, 480),
        xyz=xyz,
        X_WC=X_WC,
    )


def _rotz(points, centre, angle):
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return (points - centre) @ R.T + centre


def _leaf_points(rng, n, angle):
    """Points on both faces of the door leaf at hinge angle ``angle``."""
    x = rng.uniform(0.53, 0.8, n)
    z = rng.uniform(0.02, 0.15, n)
    y = 0.2 + rng.choice([-0.01, 0.01], n)
    return _rotz(np.stack([x, y, z], axis=1), np.array([0.5, 0.2, 0.0]), angle)


@pytest.fixture(scope="module")
def door(tmp_path_factory):
    return load_target_model(_door_file(tmp_path_factory.mktemp("door")))


def test_features_go_to_the_link_whose_box_holds_them(door):
    rng = np.random.default_rng(0)
    leaf = _leaf_points(rng, 20, 0.5)
    table = np.stack([rng.uniform(0.3, 0.9, 10), rng.uniform(-0.3, 0.0, 10), np.zeros(10)], 1)
    labels, names = label_features(door, {"joint_0_1": 0.5}, np.concatenate([leaf, table]))
    assert set(names) == {"body_0", "body_1"}
    # Beside the hinge the post's (smaller) box holds leaf points too: ambiguous there.
    off_hinge = np.linalg.norm(leaf[:, :2] - [0.5, 0.2], axis=1) > 0.04
    assert np.count_nonzero(off_hinge) >= 15
    assert np.all(labels[:20][off_hinge] == names.index("body_1"))
    assert np.all(labels[20:] == -1)
    # The leaf's box is as thin as its points: features 1.5 cm off its plane (an axis
    # estimated a little off) still go to it.
    normal = np.array([-math.sin(0.5), math.cos(0.5), 0.0])
    shifted, _ = label_features(door, {"joint_0_1": 0.5}, leaf[off_hinge] + 0.015 * normal)
    assert np.all(shifted == names.index("body_1"))
    # At another configuration the same points (but those near the hinge) are not in the
    # leaf's box any more.
    far = np.linalg.norm(leaf[:, :2] - [0.5, 0.2], axis=1) > 0.05
    labels, _ = label_features(door, {"joint_0_1": 1.2}, leaf[far])
    assert np.count_nonzero(labels == names.index("body_1")) == 0


@pytest.mark.parametrize("change_deg", [7.0, -12.0, 0.0])
def test_revolute_change_from_tracks_with_noise_and_outliers(door, change_deg):
    rng = np.random.default_rng(1)
    q0 = 0.4
    change = math.radians(change_deg)
    p0 = _leaf_points(rng, 60, q0)
    p1 = _rotz(p0, np.array([0.5, 0.2, 0.0]), change) + rng.normal(0, 0.001, p0.shape)
    p1[:6] += rng.normal(0, 0.05, (6, 3))  # bad features
    p1[6:20] = p0[6:20]  # static features in the leaf's box (e.g. the table at its edge)
    static = np.stack([rng.uniform(0.3, 0.9, 30), rng.uniform(-0.3, 0.0, 30), np.zeros(30)], 1)
    P0, P1 = np.concatenate([p0, static]), np.concatenate([p1, static])
    q1, details, labels = observe_change(
        door, {"joint_0_1": q0}, _tracks(P0, P1, _camera(), lost=[70, 71])
    )
    assert q1["joint_0_1"] - q0 == pytest.approx(change, abs=math.radians(0.3))
    d = details["joint_0_1"]
    # (A bad feature whose error lies mostly along the viewing ray is a depth jump: left out.)
    assert d["observed"] and 54 <= d["features"] <= 60
    # With motion, the features that moved decide (those beside the hinge move < 8 mm).
    assert d["inliers"] >= 30 if change_deg else d["inliers"] >= 54
    assert d["rms_m"] < 0.003
    assert np.all(labels[60:] == -1)
    assert d["fit"] == "joint"  # the model's hinge is the real one: its motion decides


def test_a_hinge_off_the_real_pivot_reads_the_change_from_the_rigid_motion(door):
    """The leaf really turns 15 degrees about a pivot 2.5 cm from the model's hinge: turned
    about the model's hinge, its far features land centimetres off, and few fit; one rigid
    motion fits them all, and its rotation about the hinge's axis is the change."""
    rng = np.random.default_rng(4)
    q0, change = 0.4, math.radians(-15.0)
    p0 = _leaf_points(rng, 60, q0)
    p1 = _rotz(p0, np.array([0.52, 0.185, 0.0]), change) + rng.normal(0, 0.0007, p0.shape)
    q1, details, _ = observe_change(door, {"joint_0_1": q0}, _tracks(p0, p1, _camera()))
    d = details["joint_0_1"]
    assert d["observed"] and d["fit"] == "rigid" and d["inliers"] >= 55
    assert q1["joint_0_1"] - q0 == pytest.approx(change, abs=math.radians(0.2))
    joint_only, _, _ = observe_change(
        door, {"joint_0_1": q0}, _tracks(p0, p1, _camera()), ReperceptionConfig(rigid_share=1e-9)
    )
    assert abs(joint_only["joint_0_1"] - q0 - change) > math.radians(0.5)  # what it was


def test_a_hinge_a_few_mm_off_reads_the_turn_from_the_rigid_rotation(door):
    """The laptop task: the model's hinge lay a few mm from the real one, toward the
    screen's features, so the model's joint motion still fitted every feature (an 8 deg
    turn misplaces them by 1.7 mm) but over-read each turn by ~6 % (-12.68 deg for
    -11.91), with a larger RMS error than one rigid motion's (here 1.6 times). The rigid
    motion's rotation about the axis does not depend on the pivot."""
    rng = np.random.default_rng(5)
    q0, change = 0.4, math.radians(-8.0)
    p0 = _leaf_points(rng, 60, q0)
    pivot = np.array([0.5, 0.2, 0.0]) - 0.012 * np.array([math.cos(q0), math.sin(q0), 0.0])
    p1 = _rotz(p0, pivot, change) + rng.normal(0, 0.0003, p0.shape)
    tracks = _tracks(p0, p1, _camera())
    joint_fit, details, _ = observe_change(door, {"joint_0_1": q0}, tracks)
    assert details["joint_0_1"]["fit"] == "joint"
    assert abs(joint_fit["joint_0_1"] - q0 - change) > math.radians(0.15)
    rigid, details, _ = observe_change(
        door, {"joint_0_1": q0}, tracks, ReperceptionConfig(rigid_turns="always")
    )
    assert details["joint_0_1"]["fit"] == "rigid"
    assert rigid["joint_0_1"] - q0 == pytest.approx(change, abs=math.radians(0.05))


def test_closed_loop_adds_the_approach_and_the_push_changes(door):
    """An approach that brushes the object turns the joint before the push phase: the
    re-perceived change is the approach window's plus the push window's (the tracker
    restarts at the push phase); a push without approach tracks counts its own only."""
    rng = np.random.default_rng(4)
    leaf0 = _leaf_points(rng, 40, 0.3)
    hinge = np.array([0.5, 0.2, 0.0])
    turns = []  # (approach, push) degrees of each interaction

    class FakeInteractivePerception:
        config = ExploreConfig()

        def clearance_points(self):
            return None

        def run_interaction(self, command, extra_object_points=None):
            a, b = (3.0, 4.0) if len(turns) % 2 == 0 else (0.0, 4.0)
            start = math.radians(sum(x + y for x, y in turns))
            turns.append((a, b))
            mid = start + math.radians(a)
            approach = _tracks(_rotz(leaf0, hinge, start), _rotz(leaf0, hinge, mid), _camera())
            push = _tracks(
                _rotz(leaf0, hinge, mid), _rotz(leaf0, hinge, mid + math.radians(b)), _camera()
            )
            if len(turns) == 3:
                approach = None  # e.g. the push phase began at once
            return SimpleNamespace(tracks=push, approach_tracks=approach)

    result, pushes = run_closed_loop(
        FakeInteractivePerception(), door, {"joint_0_1": 0.3}, {"joint_0_1": 0.6}, budget=3
    )
    assert len(pushes) == len(turns) == 3
    observed = [math.degrees(p.q_after["joint_0_1"] - p.q_before["joint_0_1"]) for p in pushes]
    assert observed == pytest.approx([7.0, 4.0, 4.0], abs=0.3)
    assert pushes[0].details["joint_0_1"]["approach_change"] == pytest.approx(
        math.radians(3.0), abs=math.radians(0.3)
    )


def test_closed_loop_counts_each_push_from_the_first_surface_the_depth_points_show(door):
    """A surface in front of the planned contact (a handle) moves the contact back to it."""
    g = np.arange(-0.3, 0.3, 0.005)
    slab = np.stack(np.meshgrid(g + 0.6, g, np.arange(0.0, 0.3, 0.005)), -1).reshape(-1, 3)
    sent, extras = [], []

    class FakeInteractivePerception:
        config = ExploreConfig()

        def clearance_points(self):
            return slab

        def run_interaction(self, command, extra_object_points=None):
            sent.append(command)
            extras.append(extra_object_points)
            still = _leaf_points(np.random.default_rng(1), 40, 0.3)
            return SimpleNamespace(tracks=_tracks(still, still, _camera()), approach_tracks=None)

    result, _ = run_closed_loop(
        FakeInteractivePerception(), door, {"joint_0_1": 0.3}, {"joint_0_1": 0.6}, budget=1
    )
    planned = result.history[0].plan.command
    d = planned.direction_W
    # The slab fills the fingertip's path: the first touch is the look-ahead (6 cm) back.
    back = (planned.contact_point_W - sent[0].contact_point_W) @ d
    assert back == pytest.approx(0.06, abs=0.006)
    assert np.allclose(sent[0].direction_W, d) and sent[0].distance == planned.distance
    # The controller's clearance also gets the model's links where the estimate puts them
    # (the camera may not see them all).
    door.set_configuration({"joint_0_1": 0.3})
    np.testing.assert_allclose(extras[0], door.surface_points_W(0.01))


def test_a_leaf_seen_off_its_box_is_re_perceived_from_the_features_that_moved(door):
    """The leaf's features stand 4 cm off the model's leaf box (its axis a little off), in
    no box; still features of the frame fill the leaf's box. The features that moved give
    the change; without motion the box's still features say 0."""
    rng = np.random.default_rng(5)
    q0, change = 0.4, math.radians(-9.0)
    hinge = np.array([0.5, 0.2, 0.0])
    normal = np.array([-math.sin(q0), math.cos(q0), 0.0])
    leaf = _leaf_points(rng, 50, q0)
    leaf = leaf[np.linalg.norm(leaf[:, :2] - hinge[:2], axis=1) > 0.06] + 0.04 * normal
    still = _leaf_points(rng, 40, q0)  # frame features in the leaf's box
    P0 = np.concatenate([leaf, still])
    P1 = np.concatenate([_rotz(leaf, hinge, change), still])
    tracks = _tracks(P0, P1, _camera())
    q1, details, labels = observe_change(door, {"joint_0_1": q0}, tracks)
    assert np.all(labels[: len(leaf)] == -1)  # in no box
    assert q1["joint_0_1"] - q0 == pytest.approx(change, abs=math.radians(0.3))
    assert details["joint_0_1"]["moved_features"] == len(leaf)
    q2, details, _ = observe_change(door, {"joint_0_1": q0}, _tracks(P0, P0, _camera()))
    assert q2["joint_0_1"] == pytest.approx(q0, abs=math.radians(0.1))
    assert "moved_features" not in details["joint_0_1"]


def test_features_that_no_joint_change_explains_leave_the_joint_unobserved(door):
    """Features in the leaf's box that scatter (bad tracks, an occluding arm): no change of
    the joint fits enough of them, so the joint is not observed and keeps its value."""
    rng = np.random.default_rng(6)
    q0 = 0.4
    p0 = _leaf_points(rng, 30, q0)
    p1 = p0 + rng.normal(0.0, 0.03, p0.shape)  # each one somewhere else
    q1, details, _ = observe_change(door, {"joint_0_1": q0}, _tracks(p0, p1, _camera()))
    assert q1["joint_0_1"] == q0
    assert not details["joint_0_1"]["observed"] and details["joint_0_1"]["inliers"] < 6


def test_prismatic_change_and_too_few_features(tmp_path):
    drawer = load_target_model(_write(tmp_path, DRAWER_SDF))
    assert drawer.joints["joint_0_2"].lower == pytest.approx(0.0)
    rng = np.random.default_rng(2)
    q0 = 0.05  # the drawer is out by 5 cm (along -x)
    p0 = np.stack(
        [rng.uniform(0.51, 0.59, 40) - q0, rng.uniform(-0.12, 0.12, 40), np.full(40, 0.09)], 1
    )
    p1 = p0 + np.array([-0.023, 0.0, 0.0]) + rng.normal(0, 0.0005, p0.shape)
    q1, details, _ = observe_change(drawer, {"joint_0_2": q0}, _tracks(p0, p1, _camera()))
    assert q1["joint_0_2"] == pytest.approx(q0 + 0.023, abs=0.001)
    # Only 4 features on the drawer: not observed, the estimate is kept.
    q2, details, _ = observe_change(drawer, {"joint_0_2": q0}, _tracks(p0[:4], p1[:4], _camera()))
    assert q2["joint_0_2"] == q0 and not details["joint_0_2"]["observed"]


def test_floating_base_and_joint_together(tmp_path):
    """A door whose post floats: the base's motion is found first, then the hinge's."""
    model = load_target_model(_door_file(tmp_path, fix=""))
    assert model.floating_bodies == ("body_0",)
    rng = np.random.default_rng(3)
    post = np.stack(
        [rng.uniform(0.491, 0.509, 20), rng.choice([0.191, 0.209], 20), rng.uniform(0.01, 0.2, 20)],
        1,
    )
    leaf = _leaf_points(rng, 40, 0.3)
    X0 = np.eye(4)
    q0 = {"joint_0_1": 0.3, "body_0": X0}
    # The whole door turns 5 degrees about z through (0.6, 0, 0) and slides 1 cm; the leaf
    # turns 10 degrees more about the hinge.
    base_turn, hinge_turn = math.radians(5.0), math.radians(10.0)

    def base_motion(p):
        return _rotz(p, np.array([0.6, 0.0, 0.0]), base_turn) + np.array([0.01, 0.0, 0.0])

    p1_post = base_motion(post)
    p1_leaf = base_motion(_rotz(leaf, np.array([0.5, 0.2, 0.0]), hinge_turn))
    tracks = _tracks(np.concatenate([post, leaf]), np.concatenate([p1_post, p1_leaf]), _camera())
    q1, details, _ = observe_change(model, q0, tracks, ReperceptionConfig(min_features=6))
    assert details["body_0"]["observed"]
    X = np.asarray(q1["body_0"])
    assert math.atan2(X[1, 0], X[0, 0]) == pytest.approx(base_turn, abs=1e-6)
    assert q1["joint_0_1"] - 0.3 == pytest.approx(hinge_turn, abs=math.radians(0.1))


FREE_DRAWER_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="free_drawer">
  <link name="body_0">
    <inertial><mass>0.2</mass></inertial>
    <collision name="front"><pose>0.45 0 0.06 0 0 0</pose>
      <geometry><box><size>0.02 0.25 0.1</size></box></geometry></collision>
  </link>
  <link name="body_1">
    <inertial><mass>5</mass></inertial>
    <collision name="cabinet"><pose>0.75 0 0.1 0 0 0</pose>
      <geometry><box><size>0.5 0.3 0.2</size></box></geometry></collision>
  </link>
  <joint name="joint_0_1" type="prismatic"><parent>body_0</parent><child>body_1</child>
    <axis><xyz>1 0 0</xyz><limit><lower>-0.1</lower><upper>0.2</upper></limit></axis>
  </joint>
</model></sdf>
"""


def test_a_free_parent_pushed_into_its_still_child(tmp_path):
    """A free drawer (the parent: perception saw only its front) pushed 2 cm into its
    still cabinet (the child): the drawer's top, inside the cabinet's box, moves with the
    drawer and must not count as the joint's motion; the cabinet's still features moved
    relative to the drawer, and give the joint's change."""
    model = load_target_model(_write(tmp_path, FREE_DRAWER_SDF))
    assert model.floating_bodies == ("body_0",)
    rng = np.random.default_rng(4)
    front = np.stack([np.full(20, 0.44), rng.uniform(-0.1, 0.1, 20), rng.uniform(0.02, 0.1, 20)], 1)
    top = np.stack([rng.uniform(0.52, 0.7, 30), rng.uniform(-0.1, 0.1, 30), np.full(30, 0.11)], 1)
    cabinet = np.stack(
        [rng.uniform(0.75, 0.95, 40), rng.uniform(-0.14, 0.14, 40), np.full(40, 0.2)], 1
    )
    push = np.array([0.02, 0.0, 0.0])
    p0 = np.concatenate([front, top, cabinet])
    p1 = np.concatenate([front + push, top + push, cabinet]) + rng.normal(0, 0.0005, p0.shape)
    q0 = {"joint_0_1": 0.0, "body_0": np.eye(4)}
    q1, details, _ = observe_change(model, q0, _tracks(p0, p1, _camera()))
    assert details["body_0"]["observed"]
    assert np.asarray(q1["body_0"])[:3, 3] == pytest.approx(push, abs=0.001)
    assert details["joint_0_1"]["observed"]
    assert q1["joint_0_1"] == pytest.approx(-0.02, abs=0.001)
    # Told the push was on the drawer, the slide is fitted from the drawer's own features
    # with the cabinet held still, even with only 8 of its 20 features tracked to the end
    # (the fingertip hides the rest), 3 of them badly, and no features on the cabinet.
    p1_bad = p1.copy()
    p1_bad[:3] = p0[:3]
    rows = np.r_[np.arange(20), 20 + np.arange(30)]
    lost = np.arange(11, 20)
    q2, details, _ = observe_change(
        model, q0, _tracks(p0[rows], p1_bad[rows], _camera(), lost=lost), pushed="body_0"
    )
    assert details["joint_0_1"]["side"] == "parent" and details["joint_0_1"]["inliers"] == 8
    assert q2["joint_0_1"] == pytest.approx(-0.02, abs=0.001)
    assert np.asarray(q2["body_0"])[:3, 3] == pytest.approx(push, abs=0.001)


FREE_HINGE_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="free_hinge">
  <link name="body_0">
    <inertial><mass>0.3</mass></inertial>
    <collision name="screen"><pose>0.66 0.2 0.085 0 0 0</pose>
      <geometry><box><size>0.3 0.02 0.15</size></box></geometry></collision>
  </link>
  <link name="body_1">
    <inertial><mass>1</mass></inertial>
    <collision name="base"><pose>0.34 0.2 0.085 0 0 0</pose>
      <geometry><box><size>0.3 0.02 0.15</size></box></geometry></collision>
  </link>
  <joint name="joint_0_1" type="revolute"><parent>body_0</parent><child>body_1</child>
    <pose relative_to="body_1">0.5 0.2 0 0 0 0</pose>
    <axis><xyz>0 0 1</xyz><limit><lower>-1</lower><upper>1</upper></limit></axis>
  </joint>
</model></sdf>
"""


def test_a_pushed_free_parent_turned_about_a_pivot_a_few_mm_off(tmp_path):
    """The laptop task: the light screen is the model's free parent, pushed while the
    keyboard (the child) stays; the model's hinge lay a few mm toward the screen's
    features, and carried by the joint's motion they read each turn ~6 % too large. The
    rotation of their rigid motion does not depend on the pivot (``rigid_turns``); a
    right pivot (the scissors: RMS ratios 1.03-1.08) keeps the joint motion's reading."""
    model = load_target_model(_write(tmp_path, FREE_HINGE_SDF))
    assert model.floating_bodies == ("body_0",)
    rng = np.random.default_rng(6)
    screen = np.stack(
        [
            rng.uniform(0.53, 0.8, 60),
            0.2 + rng.choice([-0.01, 0.01], 60),
            rng.uniform(0.02, 0.15, 60),
        ],
        axis=1,
    )
    base = screen * [-1.0, 1.0, 1.0] + [1.0, 0.0, 0.0]  # mirrored about the hinge, still
    change = math.radians(-8.0)
    p0 = np.concatenate([screen, base])
    p1 = np.concatenate([_rotz(screen, np.array([0.488, 0.2, 0.0]), change), base])
    p1 = p1 + rng.normal(0, 0.0003, p1.shape)
    q0 = {"joint_0_1": 0.0, "body_0": np.eye(4)}
    tracks = _tracks(p0, p1, _camera())
    q1, details, _ = observe_change(model, q0, tracks, pushed="body_0")
    assert details["joint_0_1"]["side"] == "parent" and details["joint_0_1"]["fit"] == "rigid"
    assert q1["joint_0_1"] == pytest.approx(-change, abs=math.radians(0.05))
    old, details, _ = observe_change(
        model, q0, tracks, ReperceptionConfig(rigid_turns="never"), pushed="body_0"
    )
    assert details["joint_0_1"]["fit"] == "joint"
    assert abs(old["joint_0_1"] + change) > math.radians(0.15)
    p1_right = np.concatenate([_rotz(screen, np.array([0.5, 0.2, 0.0]), change), base])
    p1_right = p1_right + rng.normal(0, 0.0003, p1_right.shape)
    right, details, _ = observe_change(model, q0, _tracks(p0, p1_right, _camera()), pushed="body_0")
    assert details["joint_0_1"]["fit"] == "joint"
    assert right["joint_0_1"] == pytest.approx(-change, abs=math.radians(0.05))
    with pytest.raises(ValueError, match="rigid_turns"):
        ReperceptionConfig(rigid_turns="sometimes")
    with pytest.raises(ValueError, match="rigid_rms_ratio"):
        ReperceptionConfig(rigid_rms_ratio=0.9)


BLADES_YAW = math.radians(40.0)
BLADES_SDF = f"""<?xml version="1.0"?>
<sdf version="1.9"><model name="blades">
  <link name="body_0">
    <inertial><mass>0.1</mass></inertial>
    <collision name="a"><pose>0.55 0 0.004 0 0 0</pose>
      <geometry><box><size>0.24 0.012 0.008</size></box></geometry></collision>
  </link>
  <link name="body_1">
    <inertial><mass>0.1</mass></inertial>
    <collision name="b">
      <pose>{0.55 + 0.1 * math.cos(BLADES_YAW)} {0.1 * math.sin(BLADES_YAW)} 0.004
        0 0 {BLADES_YAW}</pose>
      <geometry><box><size>0.3 0.012 0.008</size></box></geometry></collision>
  </link>
  <joint name="joint_0_1" type="revolute"><parent>body_0</parent><child>body_1</child>
    <pose relative_to="body_1">0.55 0 0 0 0 0</pose>
    <axis><xyz>0 0 1</xyz><limit><lower>-1</lower><upper>1</upper></limit></axis>
  </joint>
</model></sdf>
"""


def test_a_free_parents_box_gives_back_the_childs_features_near_the_pivot(tmp_path):
    """Scissors: the still blade's box (widened to box_min_half_m) holds the turned
    blade's features near the pivot, and they turn the still blade's fit with the other:
    the joint read short (the one-diagram scissors test lagged 1.03 deg). With
    ``unmix_free_parents`` the features the child's motion carries better go to the child;
    when the blades moved as one, the joint stays."""
    model = load_target_model(_write(tmp_path, BLADES_SDF))
    pivot = np.array([0.55, 0.0, 0.0])
    d = np.array([math.cos(BLADES_YAW), math.sin(BLADES_YAW), 0.0])
    n = np.array([-d[1], d[0], 0.0])
    change = math.radians(-8.0)
    q0 = {"joint_0_1": 0.0, "body_0": np.eye(4)}
    unmix = ReperceptionConfig(unmix_free_parents=True)
    lags = {False: [], True: []}
    for seed in range(3):
        rng = np.random.default_rng(seed + 2)
        a = np.stack(
            [rng.uniform(0.44, 0.66, 60), rng.uniform(-0.004, 0.004, 60), np.full(60, 0.008)], 1
        )
        t, w = rng.uniform(-0.04, 0.24, 60), rng.uniform(-0.004, 0.004, 60)
        b = pivot + [0, 0, 0.008] + t[:, None] * d + w[:, None] * n
        p0 = np.concatenate([a, b])
        p1 = np.concatenate([a, _rotz(b, pivot, change)]) + rng.normal(0, 0.0003, p0.shape)
        tracks = _tracks(p0, p1, _camera())
        q1, details, labels = observe_change(model, q0, tracks)
        assert np.count_nonzero(labels[60:] == 0) >= 5  # the child's, in the parent's box
        lags[False].append(abs(q1["joint_0_1"] - change))
        q2, details, _ = observe_change(model, q0, tracks, unmix)
        assert details["body_0"]["unmixed"] >= 5 and details["joint_0_1"]["unmixed"] >= 5
        lags[True].append(abs(q2["joint_0_1"] - change))
        R = np.asarray(q2["body_0"])[:3, :3]  # the still blade's yaw (its roll is loose:
        assert abs(math.atan2(R[1, 0], R[0, 0])) < math.radians(0.06)  # 8 mm wide)
        # Both blades slid 5 mm together: no joint change.
        slid = p0 + [0.005, 0.0, 0.0] + rng.normal(0, 0.0003, p0.shape)
        q3, _, _ = observe_change(model, q0, _tracks(p0, slid, _camera()), unmix)
        assert q3["joint_0_1"] == pytest.approx(0.0, abs=math.radians(0.1))
    assert max(lags[True]) < math.radians(0.1) < max(lags[False])
    assert sum(lags[True]) < 0.3 * sum(lags[False])


HEAVY_PARENT_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="free_cabinet">
  <link name="body_0">
    <inertial><mass>5</mass></inertial>
    <collision name="cabinet"><pose>0.75 0 0.1 0 0 0</pose>
      <geometry><box><size>0.5 0.3 0.2</size></box></geometry></collision>
  </link>
  <link name="body_1">
    <inertial><mass>0.2</mass></inertial>
    <collision name="front"><pose>0.45 0 0.06 0 0 0</pose>
      <geometry><box><size>0.02 0.25 0.1</size></box></geometry></collision>
  </link>
  <joint name="joint_0_1" type="prismatic"><parent>body_0</parent><child>body_1</child>
    <axis><xyz>-1 0 0</xyz><limit><lower>-0.1</lower><upper>0.2</upper></limit></axis>
  </joint>
</model></sdf>
"""


def test_the_free_parent_of_a_pushed_child_is_held_still_unless_its_features_moved(tmp_path):
    """A drawer (the child: perception saw only its front) pushed 2 cm into its free
    cabinet (the parent): the drawer's top lies in the cabinet's box and moves with the
    drawer; those features outnumber the cabinet's still ones, and a free-body fit of the
    cabinet moved it with the drawer (no joint change). Told the drawer was pushed, the
    cabinet is held and the slide closes 2 cm; when the cabinet's own features move too,
    it moves."""
    model = load_target_model(_write(tmp_path, HEAVY_PARENT_SDF))
    rng = np.random.default_rng(6)
    front = np.stack([np.full(20, 0.44), rng.uniform(-0.1, 0.1, 20), rng.uniform(0.02, 0.1, 20)], 1)
    top = np.stack([rng.uniform(0.52, 0.7, 14), rng.uniform(-0.1, 0.1, 14), np.full(14, 0.11)], 1)
    cabinet = np.stack([rng.uniform(0.8, 0.95, 9), rng.uniform(-0.14, 0.14, 9), np.full(9, 0.2)], 1)
    push = np.array([0.02, 0.0, 0.0])
    p0 = np.concatenate([front, top, cabinet])
    p1 = np.concatenate([front + push, top + push, cabinet]) + rng.normal(0, 0.0003, p0.shape)
    q0 = {"joint_0_1": 0.0, "body_0": np.eye(4)}
    blind, _, _ = observe_change(model, q0, _tracks(p0, p1, _camera()))
    assert abs(blind["joint_0_1"]) < 0.002  # the cabinet "moved" with the drawer
    q1, details, _ = observe_change(model, q0, _tracks(p0, p1, _camera()), pushed="body_1")
    assert details["body_0"]["held"]
    assert np.allclose(np.asarray(q1["body_0"]), np.eye(4))
    assert q1["joint_0_1"] == pytest.approx(-0.02, abs=0.001)
    # The whole cabinet slides 1 cm too: its features moved, it is fitted, the joint refitted.
    slide = np.array([0.01, 0.0, 0.0])
    p1b = np.concatenate([front + push, top + push, cabinet + slide])
    q2, details, _ = observe_change(model, q0, _tracks(p0, p1b, _camera()), pushed="body_1")
    assert "held" not in details["body_0"] and details["body_0"]["observed"]
    assert np.asarray(q2["body_0"])[:3, 3] == pytest.approx(slide, abs=0.001)
    assert q2["joint_0_1"] == pytest.approx(-0.01, abs=0.001)


def test_a_held_parent_that_slipped_within_the_inlier_distance_is_moved_by_its_slip(tmp_path):
    """The drawer pushed 2 cm in, its free cabinet slid 2 mm back with it (within the
    4 mm inlier distance: the cabinet counts as held): the slide closed 18 mm, not 20; the
    rigid fit of the cabinet's still features finds the slip. A cabinet that did not slip
    stays where it was."""
    model = load_target_model(_write(tmp_path, HEAVY_PARENT_SDF))
    rng = np.random.default_rng(7)
    front = np.stack([np.full(20, 0.44), rng.uniform(-0.1, 0.1, 20), rng.uniform(0.02, 0.1, 20)], 1)
    cabinet = np.stack(
        [rng.uniform(0.8, 0.95, 40), rng.uniform(-0.14, 0.14, 40), rng.uniform(0.1, 0.2, 40)], 1
    )
    push, slip = np.array([0.02, 0.0, 0.0]), np.array([0.002, 0.0, 0.0])
    p0 = np.concatenate([front, cabinet])
    q0 = {"joint_0_1": 0.0, "body_0": np.eye(4)}
    for moved, closed in ((slip, 0.018), (np.zeros(3), 0.02)):
        p1 = np.concatenate([front + push, cabinet + moved]) + rng.normal(0, 0.0003, p0.shape)
        q1, details, _ = observe_change(model, q0, _tracks(p0, p1, _camera()), pushed="body_1")
        assert details["body_0"]["held"]
        assert details["body_0"]["slip_m"] == pytest.approx(np.linalg.norm(moved), abs=3e-4)
        assert q1["joint_0_1"] == pytest.approx(-closed, abs=5e-4)


def test_a_free_parent_that_moved_with_its_pushed_child_is_moved(tmp_path):
    """The push on the child moved the whole object as one (a pair of pliers pushed on
    one handle turned whole on the table): every feature of the heavy free parent went
    where the child's motion carries it. Held, the parent read the child's motion as the
    joint's (-3 mm here; the pliers -1.34 deg for 0.05); the rigid fit of its features
    moves it, and the joint stays. A cabinet with a few still features (under nine in
    ten carried) is still held."""
    model = load_target_model(_write(tmp_path, HEAVY_PARENT_SDF))
    rng = np.random.default_rng(9)
    front = np.stack([np.full(20, 0.44), rng.uniform(-0.1, 0.1, 20), rng.uniform(0.02, 0.1, 20)], 1)
    cabinet = np.stack(
        [rng.uniform(0.8, 0.95, 40), rng.uniform(-0.14, 0.14, 40), rng.uniform(0.1, 0.2, 40)], 1
    )
    shift = np.array([0.003, 0.0, 0.0])
    p0 = np.concatenate([front, cabinet])
    p1 = p0 + shift + rng.normal(0, 0.0003, p0.shape)
    q0 = {"joint_0_1": 0.0, "body_0": np.eye(4)}
    q1, details, _ = observe_change(model, q0, _tracks(p0, p1, _camera()), pushed="body_1")
    assert details["body_0"]["with_child"] and "held" not in details["body_0"]
    assert np.asarray(q1["body_0"])[:3, 3] == pytest.approx(shift, abs=1e-3)
    assert q1["joint_0_1"] == pytest.approx(0.0, abs=5e-4)
    # The drawer pushed 2 cm in: 30 features of its top in the cabinet's box move with it,
    # 5 of the cabinet stay (more than one in ten): held, as before.
    push = np.array([0.02, 0.0, 0.0])
    top = np.stack([rng.uniform(0.52, 0.7, 30), rng.uniform(-0.1, 0.1, 30), np.full(30, 0.11)], 1)
    p0 = np.concatenate([front, top, cabinet[:5]])
    p1 = np.concatenate([front + push, top + push, cabinet[:5]])
    q2, details, _ = observe_change(model, q0, _tracks(p0, p1, _camera()), pushed="body_1")
    assert details["body_0"]["held"] and "with_child" not in details["body_0"]
    assert q2["joint_0_1"] == pytest.approx(-0.02, abs=0.001)


def test_true_joint_alignment_counts_bodies_welded_to_the_world_as_the_world(tmp_path):
    """Evaluation: a model slide from the cupboard's right door (parent) to a static link
    whose features are mostly on the welded left door (child) is the true cupboard_slide
    (cabinet -> right door), reversed."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from diagrams.manipulate import true_joint_alignment
    from diagrams.objects import get_object

    model = load_target_model(_write(tmp_path, FREE_DRAWER_SDF))
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
    cupboard = get_object("cupboard")
    instances = cupboard.add_to_plant(plant)
    plant.Finalize()
    truth = cupboard.ground_truth(plant, plant.CreateDefaultContext(), instances)
    q0 = {"joint_0_1": 0.0, "body_0": np.eye(4)}
    links = {"body_0": "cupboard_right_door", "body_1": "cupboard_left_door"}
    # The model's child (the static link) moves +x per unit q relative to the door: the
    # door moves -x, the true slide's opening direction (axis -x): the same sense.
    assert true_joint_alignment(model, q0, links, truth) == {"joint_0_1": ("cupboard_slide", 1.0)}
    # The cabinet itself or the picture cube on it: the same.
    for static in ("cupboard_cabinet", "cupboard_picture_cube"):
        links = {"body_0": "cupboard_right_door", "body_1": static}
        assert true_joint_alignment(model, q0, links, truth)["joint_0_1"] == ("cupboard_slide", 1.0)
    # A moving link on a static one's features: the slide's child is the static link.
    links = {"body_0": "cupboard_left_door", "body_1": "cupboard_picture_cube"}
    assert true_joint_alignment(model, q0, links, truth) == {}


def test_tracks_without_depth_are_refused(door):
    t = _tracks(np.zeros((3, 3)) + [0.6, 0.2, 0.1], np.zeros((3, 3)) + [0.6, 0.2, 0.1], _camera())
    no_depth = FeatureTracks(
        ids=t.ids, uv=t.uv, valid=t.valid, colors=t.colors, t=t.t, K=t.K, image_size=(640, 480)
    )
    with pytest.raises(ValueError, match="xyz"):
        observe_change(door, {"joint_0_1": 0.0}, no_depth)


# ------------------------------------------------------- features found again in a view

K_VIEW = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _smooth_texture(rng, shape):
    import cv2

    noise = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.2)
    return cv2.normalize(noise, None, 0, 255, cv2.NORM_MINMAX).astype(np.float32)


def _render_door(angle, textures):
    """Ray-cast RGB-D view of the door model's leaf face (y = 0.19 m, 1 mm texels) at
    hinge ``angle`` over the textured table (z = 0): (rgb, depth, X_WC)."""
    import cv2

    leaf_tex, table_tex = textures
    X_WC = _camera()
    v, u = np.mgrid[0:480, 0:640].astype(float)
    rays_C = np.stack([(u - 320) / 500.0, (v - 240) / 500.0, np.ones_like(u)], axis=-1)
    rays_W = rays_C @ X_WC[:3, :3].T
    eye = X_WC[:3, 3]
    hinge = np.array([0.5, 0.2, 0.0])
    c, s = math.cos(-angle), math.sin(-angle)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])  # world -> leaf frame (about the hinge)
    e_L, d_L = R @ (eye - hinge) + hinge, rays_W @ R.T
    t_leaf = (0.19 - e_L[1]) / d_L[..., 1]
    x_L = e_L[0] + t_leaf * d_L[..., 0]
    z_L = e_L[2] + t_leaf * d_L[..., 2]
    on_leaf = (t_leaf > 0) & (x_L > 0.51) & (x_L < 0.8) & (z_L > 0.01) & (z_L < 0.16)
    t_table = -eye[2] / rays_W[..., 2]
    x_T = eye[0] + t_table * rays_W[..., 0]
    y_T = eye[1] + t_table * rays_W[..., 1]
    grey = cv2.remap(
        table_tex,
        ((x_T - 0.2) * 1000).astype(np.float32),
        ((y_T + 0.3) * 1000).astype(np.float32),
        cv2.INTER_LINEAR,
    )
    leaf = cv2.remap(
        leaf_tex,
        ((x_L - 0.5) * 1000).astype(np.float32),
        ((z_L - 0.0) * 1000).astype(np.float32),
        cv2.INTER_LINEAR,
    )
    grey = np.where(on_leaf, leaf, grey)
    depth = np.where(on_leaf, t_leaf, t_table)  # rays_C has z = 1: t is the depth
    rgb = np.clip(np.stack([grey, 0.6 * grey + 40, 255 - grey], axis=-1), 0, 255)
    return rgb.astype(np.uint8), depth.astype(np.float32), X_WC, on_leaf


def _view_tracks(rgb, depth, X_WC, hidden):
    """One interaction window's tracks that see ``rgb`` at both ends, the features where
    ``hidden`` is True lost from the first frame on (the arm covers them)."""
    import cv2

    from perception.tracking import backproject

    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    uv = cv2.goodFeaturesToTrack(gray, 500, 0.01, 5, blockSize=7).reshape(-1, 2).astype(float)
    ij = np.rint(uv).astype(int)
    xyz = backproject(K_VIEW, uv, depth[ij[:, 1], ij[:, 0]])
    seen = ~hidden[ij[:, 1], ij[:, 0]]
    n = len(uv)
    valid = np.stack([seen, seen], axis=1)
    uvs = np.where(valid[..., None], np.stack([uv, uv], axis=1), np.nan)
    return FeatureTracks(
        ids=np.arange(n),
        uv=uvs,
        valid=valid,
        colors=np.zeros((n, 3), np.uint8),
        t=np.array([0.0, 1.0]),
        K=K_VIEW,
        image_size=(640, 480),
        xyz=np.where(valid[..., None], np.stack([xyz, xyz], axis=1), np.nan),
        first_image=rgb,
        X_WC=X_WC,
    )


@pytest.mark.parametrize("turn_deg", [9.0, 20.0])
def test_a_link_hidden_through_the_push_is_read_from_the_first_and_last_views(door, turn_deg):
    """The arm covers the leaf from the push phase's first frame to its last (as a planar
    chain's middle link when it is pushed): the push window sees no leaf feature. The
    approach's first image, before the arm came, and the view at the end, after it left,
    both show the leaf: its features found again there read the turn (9 deg: found near
    the hinge first, then all of them from that estimate; 20 deg: none where the leaf was,
    so the hinge is searched for by the features found)."""
    from planning.reperception import CameraView, observe_interaction

    rng = np.random.default_rng(7)
    textures = (_smooth_texture(rng, (170, 320)), _smooth_texture(rng, (900, 800)))
    q0, turn = 0.3, math.radians(turn_deg)
    rgb0, depth0, X_WC, leaf0 = _render_door(q0, textures)
    rgb1, depth1, _, leaf1 = _render_door(q0 + turn, textures)
    approach = _view_tracks(rgb0, depth0, X_WC, np.zeros_like(leaf0))
    push = _view_tracks(rgb0, depth0, X_WC, leaf0 | leaf1)  # the leaf hidden all through
    q = {"joint_0_1": q0}
    blind, details, _ = observe_interaction(door, q, approach, push)
    assert not details["joint_0_1"]["observed"] and blind["joint_0_1"] == pytest.approx(q0)
    view = CameraView(rgb1, depth1)
    q1, details, _ = observe_interaction(door, q, approach, push, final_view=view)
    d = details["joint_0_1"]
    assert d["observed"] and d["read"] == "span" and d["found_again"] >= 30
    assert q1["joint_0_1"] - q0 == pytest.approx(turn, abs=math.radians(0.3))
    # With the arm still over the leaf in the last view, nothing is found there.
    covered = CameraView(rgb1, depth1, mask=leaf1)
    q2, details, _ = observe_interaction(door, q, approach, push, final_view=covered)
    assert not details["joint_0_1"]["observed"] and q2["joint_0_1"] == pytest.approx(q0)
    off = ReperceptionConfig(find_again=False)
    q3, _, _ = observe_interaction(door, q, approach, push, off, final_view=view)
    assert q3["joint_0_1"] == pytest.approx(q0)
    with pytest.raises(ValueError, match="final_view.depth"):
        observe_interaction(door, q, approach, push, final_view=CameraView(rgb1, depth1[:10]))


def test_the_estimate_after_exploring_is_checked_against_the_last_view():
    """The cupboard at tasks seed 6 (session 18): the shape-and-motion estimate lost the
    door's pose early in the discovery push, its perceived coordinate stopped at 47 of
    170 mm, and the plan put the modelled door 128 mm from the real one. Here the leaf
    turned 9 deg while its coordinate stopped at 2 deg: the last view reads 9 deg, which
    replaces the estimate and widens the observed range; a coordinate that agrees, one
    that went farther or the other way, or no view, leaves both as they were."""
    from diagrams.manipulate import initial_estimate, reread_exploration
    from perception.evidence import PushCommand
    from planning.target_mpc import target_model_from_kinematic_model
    from tests.planning.test_target_mpc import _discovered_door

    rng = np.random.default_rng(11)
    textures = (_smooth_texture(rng, (170, 320)), _smooth_texture(rng, (900, 800)))
    turn = math.radians(9.0)
    rgb0, depth0, X_WC, leaf0 = _render_door(0.0, textures)
    rgb1, depth1, _, leaf1 = _render_door(turn, textures)
    record = SimpleNamespace(
        tracks=_view_tracks(rgb0, depth0, X_WC, leaf0 | leaf1),
        approach_tracks=_view_tracks(rgb0, depth0, X_WC, np.zeros_like(leaf0)),
        last_rgb=rgb1,
        last_depth=depth1,
        last_arm=np.zeros_like(leaf1),
        command=PushCommand(
            contact_point_W=[0.75, 0.18, 0.05], direction_W=[0, 1, 0], distance=0.05, link=1
        ),
    )
    door = _discovered_door()

    def explored(q_tail):
        joint = dataclasses.replace(
            door.joints[0], q=np.array([0.0, q_tail]), q_range=np.sort([0.0, q_tail])
        )
        km = dataclasses.replace(door, joints=(joint,))
        model = target_model_from_kinematic_model(km)
        return km, model, initial_estimate(km, model, record.tracks)

    km, model, q0 = explored(math.radians(2.0))
    assert q0["joint_0_1"] == pytest.approx(math.radians(1.0))  # the median of 0 and 2
    km1, model1, q1, notes = reread_exploration(km, model, q0, record)
    assert q1["joint_0_1"] == pytest.approx(turn, abs=math.radians(0.3))
    assert len(notes) == 1 and "joint_0_1" in notes[0] and "stopped at 1.0 deg" in notes[0]
    assert model1 is not model and model1.joints["joint_0_1"].upper == pytest.approx(
        q1["joint_0_1"]
    )
    assert km1.joints[0].q_range[1] == pytest.approx(q1["joint_0_1"])
    # Within the disagreement allowed (the median of 0 and 18 deg): as it was.
    km, model, q0 = explored(math.radians(18.0))
    same = reread_exploration(km, model, q0, record)
    assert same[0] is km and same[1] is model and same[2] == q0 and same[3] == []
    # Short of where the tracking saw the leaf (30 deg), or the other way (-6 deg): the
    # view contradicts the tracking, and the estimate is kept.
    for tracked in (30.0, -6.0):
        km, model, q0 = explored(math.radians(tracked))
        assert reread_exploration(km, model, q0, record)[2:] == (q0, [])
    # No view at the end, or a coordinate from an earlier interaction: as it was.
    km, model, q0 = explored(math.radians(2.0))
    blind = SimpleNamespace(**{**vars(record), "last_depth": None})
    assert reread_exploration(km, model, q0, blind)[2] == q0
    assert reread_exploration(km, model, q0, None)[2] == q0
    longer = dataclasses.replace(km.joints[0], q=np.array([0.0, 0.01, math.radians(2.0)]))
    older = dataclasses.replace(km, joints=(longer,))
    assert reread_exploration(older, model, q0, record)[2] == q0
    with pytest.raises(ValueError, match="disagreement_deg"):
        reread_exploration(km, model, q0, record, disagreement_deg=0.0)


def test_the_last_view_is_read_from_where_the_model_was_built(monkeypatch):
    """Drawers seeds 2 and 3 (session 18): the drawer floated and the cabinet hung from it.
    Read again from the estimate's floating pose (after the push) with the joint at its
    start, the cabinet's slide read -137 mm for +140. The reading starts where the model's
    geometry is: the revised joint at 0, the floating link at its model pose."""
    import diagrams.manipulate as manipulate
    from diagrams.manipulate import reread_exploration
    from perception.evidence import DiscoveredJoint, PushCommand
    from planning.target_mpc import target_model_from_kinematic_model
    from tests.planning.test_target_mpc import _discovered_door

    door = _discovered_door()
    free = DiscoveredJoint(parent=-1, child=0, type="disconnected", confidences=[0, 0, 0, 1.0])
    hinge = dataclasses.replace(door.joints[0], q=np.array([0.0, 0.2]))
    km = dataclasses.replace(
        door,
        bodies=(dataclasses.replace(door.bodies[0], static=False), door.bodies[1]),
        joints=(free, hinge),
    )
    model = target_model_from_kinematic_model(km)
    assert model.floating_bodies == ("body_0",)
    built = model.model_configuration()
    moved = np.array(built["body_0"])
    moved[:3, 3] += [0.0, 0.14, 0.0]  # the floating link's estimate after the push
    model.set_configuration({"joint_0_1": 0.2, "body_0": moved})
    assert np.allclose(model.model_configuration()["body_0"], built["body_0"])  # as built
    seen = []

    def observe(model, before, approach, tracks, config=None, **kw):
        seen.append(before)
        return dict(before), {}, None

    monkeypatch.setattr(manipulate, "observe_interaction", observe)
    record = SimpleNamespace(
        tracks=SimpleNamespace(num_frames=2),
        approach_tracks=SimpleNamespace(num_frames=2),
        last_rgb=np.zeros((4, 4, 3), np.uint8),
        last_depth=np.zeros((4, 4), np.float32),
        last_arm=np.zeros((4, 4), bool),
        command=PushCommand(
            contact_point_W=[0.75, 0.18, 0.05], direction_W=[0, 1, 0], distance=0.05, link=1
        ),
    )
    q0 = {"joint_0_1": 0.2, "body_0": moved}
    assert reread_exploration(km, model, q0, record)[2] == q0  # nothing read: as it was
    (before,) = seen
    assert before["joint_0_1"] == 0.0
    assert np.allclose(before["body_0"], built["body_0"])


def test_closed_loop_reads_a_hidden_link_from_the_interactions_last_view(door):
    """``run_closed_loop`` gives the re-perception each interaction's last view (color,
    depth, arm mask): a push whose window never saw the leaf still moves the estimate."""
    rng = np.random.default_rng(8)
    textures = (_smooth_texture(rng, (170, 320)), _smooth_texture(rng, (900, 800)))
    angles = [0.3, 0.3 + math.radians(6.0)]

    class FakeInteractivePerception:
        config = ExploreConfig(park=True)

        def clearance_points(self):
            return None

        def run_interaction(self, command, extra_object_points=None):
            rgb0, depth0, X_WC, leaf0 = _render_door(angles[0], textures)
            rgb1, depth1, _, leaf1 = _render_door(angles[1], textures)
            return SimpleNamespace(
                tracks=_view_tracks(rgb0, depth0, X_WC, leaf0 | leaf1),
                approach_tracks=_view_tracks(rgb0, depth0, X_WC, np.zeros_like(leaf0)),
                last_rgb=rgb1,
                last_depth=depth1,
                last_arm=np.zeros_like(leaf1),
            )

    _, pushes = run_closed_loop(
        FakeInteractivePerception(), door, {"joint_0_1": 0.3}, {"joint_0_1": 0.5}, budget=1
    )
    assert len(pushes) == 1
    change = pushes[0].q_after["joint_0_1"] - pushes[0].q_before["joint_0_1"]
    assert change == pytest.approx(math.radians(6.0), abs=math.radians(0.3))
    assert pushes[0].details["joint_0_1"]["read"] == "span"
    # Without the park the arm covers the link at both ends: the last view is not used.
    FakeInteractivePerception.config = ExploreConfig(park=False)
    _, pushes = run_closed_loop(
        FakeInteractivePerception(), door, {"joint_0_1": 0.3}, {"joint_0_1": 0.5}, budget=1
    )
    assert "read" not in pushes[0].details["joint_0_1"]


# --------------------------------------------------------------------------- closed loop


@pytest.mark.slow
def test_closed_loop_in_the_station_on_scissors(tmp_path, capsys):
    """Scissors lying free on the table, pushed to -12 degrees of their pivot (a few
    minutes under load): the model is the catalog's own SDF (known geometry, joint at 0 at
    the start), every joint change is re-perceived from the camera. (At 320x240 the LK
    features on the 8 mm blades lag the motion and see about half the true change, so
    the test runs at 640x480.)"""
    from diagrams.objects import get_object

    (name, text), *_ = get_object("scissors").model_texts()
    model = _write(tmp_path, text, "scissors.sdf")
    out = tmp_path / "out"
    argv = ["manipulate", "--object", "scissors", "--model", str(model)]
    argv += ["--target=scissors_pivot=-12deg", "--pushes", "3", "--out", str(out)]
    status = cli.main(argv)
    captured = capsys.readouterr()
    report = json.loads((out / "report.json").read_text())
    assert report["schema"] == "ipm.manipulate"
    assert report["pushes_used"] >= 1
    assert report["stop_reason"] in ("reached", "budget spent", "infeasible")
    first = report["pushes"][0]
    assert first["phase"] == "done", captured.out
    # The re-perceived change of the first push agrees with the truth within 2 degrees.
    assert first["true_change"] is not None
    assert abs(first["observed_change"] - first["true_change"]) < math.radians(2.0)
    assert (out / "push_01_before.png").is_file() and (out / "push_01_after.png").is_file()
    if status == 0:
        assert report["reached"]
        assert abs(report["error_estimated"]["scissors_pivot"]) <= math.radians(2.0)


CHAIN_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="chain">
  <link name="body_0">
    <collision name="link_0"><pose>0.42 0 0.005 0 0 0</pose>
      <geometry><box><size>0.16 0.1 0.01</size></box></geometry></collision>
  </link>
  <joint name="fix" type="fixed"><parent>world</parent><child>body_0</child></joint>
  <link name="body_1">
    <inertial><mass>0.05</mass></inertial>
    <collision name="link_1"><pose>0.58 0 0.015 0 0 0</pose>
      <geometry><box><size>0.16 0.1 0.01</size></box></geometry></collision>
  </link>
  <joint name="joint_0_1" type="revolute"><parent>body_0</parent><child>body_1</child>
    <pose relative_to="body_1">0.5 0 0 0 0 0</pose>
    <axis><xyz>0 0 1</xyz><limit><lower>-1.7</lower><upper>1.7</upper></limit></axis>
  </joint>
  <link name="body_2">
    <inertial><mass>0.05</mass></inertial>
    <collision name="link_2"><pose>0.74 0 0.005 0 0 0</pose>
      <geometry><box><size>0.16 0.1 0.01</size></box></geometry></collision>
  </link>
  <joint name="joint_1_2" type="revolute"><parent>body_1</parent><child>body_2</child>
    <pose relative_to="body_2">0.66 0 0 0 0 0</pose>
    <axis><xyz>0 0 1</xyz><limit><lower>-1.7</lower><upper>1.7</upper></limit></axis>
  </joint>
</model></sdf>
"""


def test_joints_in_series_are_refit_together_to_all_their_links_features(tmp_path):
    """A chain whose pushed middle link the arm hides (8 noisy features left) and whose
    last link is seen well: fitted one by one, too few of the middle link's features fit
    a change, so the first joint is not observed and the second takes the whole turn
    (-11 deg); fitted together, the last link's motion fixes both."""
    chain = load_target_model(_write(tmp_path, CHAIN_SDF))
    rng = np.random.default_rng(4)

    a0, a1 = np.array([0.5, 0.0, 0.0]), np.array([0.66, 0.0, 0.0])
    turn0, turn1 = math.radians(-9.0), math.radians(-2.0)
    p0_1 = np.c_[rng.uniform(0.51, 0.65, 8), rng.uniform(-0.045, 0.045, 8), np.full(8, 0.02)]
    p0_2 = np.c_[rng.uniform(0.67, 0.81, 60), rng.uniform(-0.045, 0.045, 60), np.full(60, 0.01)]
    p1_1 = _rotz(p0_1, a0, turn0) + rng.normal(0.0, 0.003, p0_1.shape)
    p1_2 = _rotz(_rotz(p0_2, a1, turn1), a0, turn0) + rng.normal(0.0, 0.0005, p0_2.shape)
    tracks = _tracks(np.concatenate([p0_1, p0_2]), np.concatenate([p1_1, p1_2]), _camera())
    q = {"joint_0_1": 0.0, "joint_1_2": 0.0}
    together, details, _ = observe_change(chain, q, tracks, pushed="body_1")
    config = ReperceptionConfig(serial_refit=False)
    alone, _, _ = observe_change(chain, q, tracks, config, pushed="body_1")
    assert details["joint_1_2"]["fit"] == "serial" and details["joint_0_1"]["observed"]
    for name, true in (("joint_0_1", turn0), ("joint_1_2", turn1)):
        assert together[name] == pytest.approx(true, abs=math.radians(0.1)), name
    errors = [abs(alone[n] - t) for n, t in (("joint_0_1", turn0), ("joint_1_2", turn1))]
    assert max(errors) > math.radians(0.3), np.degrees(errors)


def test_a_parents_features_in_its_childs_smaller_box_stay_the_parents(tmp_path):
    """A layered chain: the last link's (smaller) box reaches back over its parent's end,
    so the parent's features there are labelled the child's. They move with the parent;
    fitted as the child's they pulled the child's joint toward the parent's motion (the
    planar chain task: -8.39 deg read for -11.55). Each feature is carried by the link,
    of those whose boxes hold it, that fits it best."""
    layered = CHAIN_SDF.replace(
        "<pose>0.74 0 0.005 0 0 0</pose>\n      <geometry><box><size>0.16 0.1 0.01</size>",
        "<pose>0.72 0 0.025 0 0 0</pose>\n      <geometry><box><size>0.14 0.08 0.01</size>",
    )
    assert layered != CHAIN_SDF
    chain = load_target_model(_write(tmp_path, layered))
    rng = np.random.default_rng(7)
    a0, a1 = np.array([0.5, 0.0, 0.0]), np.array([0.66, 0.0, 0.0])
    turn0, turn1 = math.radians(2.0), math.radians(-12.0)
    # The parent: 50 features along it and 16 at its end, under the child's box.
    end = np.c_[rng.uniform(0.652, 0.66, 16), rng.uniform(-0.03, 0.03, 16), np.full(16, 0.02)]
    p0_1 = np.r_[
        np.c_[rng.uniform(0.51, 0.64, 50), rng.uniform(-0.045, 0.045, 50), np.full(50, 0.02)],
        end,
    ]
    # The pushed child, half hidden by the arm: 20 features.
    p0_2 = np.c_[rng.uniform(0.68, 0.78, 20), rng.uniform(-0.035, 0.035, 20), np.full(20, 0.03)]
    p1_1 = _rotz(p0_1, a0, turn0) + rng.normal(0.0, 0.0005, p0_1.shape)
    p1_2 = _rotz(_rotz(p0_2, a1, turn1), a0, turn0) + rng.normal(0.0, 0.0005, p0_2.shape)
    tracks = _tracks(np.concatenate([p0_1, p0_2]), np.concatenate([p1_1, p1_2]), _camera())
    q = {"joint_0_1": 0.0, "joint_1_2": 0.0}
    q_after, details, labels = observe_change(chain, q, tracks)
    names = list(chain.bodies_with_candidates)
    assert np.all(labels[50:66] == names.index("body_2"))  # the parent's end: the child's box
    assert details["joint_1_2"]["fit"] == "serial"
    for name, true in (("joint_0_1", turn0), ("joint_1_2", turn1)):
        assert q_after[name] == pytest.approx(true, abs=math.radians(0.2)), name


SLID_DOOR_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="door">
  <link name="body_0">
    <collision name="wall"><pose>0.3 0.3 0.1 0 0 0</pose>
      <geometry><box><size>0.02 0.02 0.2</size></box></geometry></collision>
  </link>
  <joint name="fix" type="fixed"><parent>world</parent><child>body_0</child></joint>
  <link name="body_2">
    <inertial><mass>1</mass></inertial>
    <collision name="post"><pose>0.49 0.2 0.1 0 0 0</pose>
      <geometry><box><size>0.02 0.02 0.2</size></box></geometry></collision>
  </link>
  <joint name="joint_0_2" type="prismatic"><parent>body_0</parent><child>body_2</child>
    <axis><xyz>0 1 0</xyz><limit><lower>-0.02</lower><upper>0.02</upper></limit></axis>
  </joint>
  <link name="body_1">
    <inertial><mass>1</mass></inertial>
    <collision name="leaf"><pose>0.66 0.2 0.085 0 0 0</pose>
      <geometry><box><size>0.3 0.02 0.15</size></box></geometry></collision>
  </link>
  <joint name="joint_2_1" type="revolute"><parent>body_2</parent><child>body_1</child>
    <pose relative_to="body_1">0.5 0.2 0 0 0 0</pose>
    <axis><xyz>0 0 1</xyz><limit><lower>-0.5</lower><upper>1.0</upper></limit></axis>
  </joint>
</model></sdf>
"""


def test_a_joint_whose_link_is_neither_seen_nor_pushed_is_not_refitted(tmp_path):
    """An office door's model with a spurious slide of a frame part (no features of its
    own, not pushed) in series with the hinge, 1 cm off the real one: the leaf's turn is
    read by the hinge alone, the slide stays; refitted with the hinge, the slide took up
    what its offset leaves (the door at tasks seed 2: +1.08 deg read, with the slide, for
    a push that moved nothing)."""
    model = load_target_model(_write(tmp_path, SLID_DOOR_SDF))
    rng = np.random.default_rng(8)
    turn = math.radians(-6.0)
    leaf = _leaf_points(rng, 80, 0.0)
    moved = _rotz(leaf, np.array([0.51, 0.2, 0.0]), turn) + rng.normal(0.0, 0.0005, leaf.shape)
    tracks = _tracks(leaf, moved, _camera())
    q = {"joint_0_2": 0.0, "joint_2_1": 0.0}
    q_after, details, _ = observe_change(model, q, tracks, pushed="body_1")
    assert q_after["joint_0_2"] == 0.0 and details["joint_2_1"]["observed"]
    assert q_after["joint_2_1"] == pytest.approx(turn, abs=math.radians(0.5))
    # The slide's link pushed (hidden by the arm): the slide is refitted with the hinge.
    q_after, details, _ = observe_change(model, q, tracks, pushed="body_2")
    assert details["joint_0_2"]["fit"] == "serial" and abs(q_after["joint_0_2"]) > 0.0005


def test_features_covered_by_a_link_that_comes_toward_the_camera_are_left_out(tmp_path):
    """A floating post whose features are mostly covered in the push by something coming
    toward the camera: LK keeps their image positions, their depth jumps onto the
    occluder (8 cm nearer, all alike: one rigid-looking motion of most features). The
    jump ends their 3-D tracks, so the post is fitted to the uncovered ones and stays."""
    model = load_target_model(_door_file(tmp_path, fix=""))
    rng = np.random.default_rng(6)
    post = np.stack(
        [rng.uniform(0.491, 0.509, 20), rng.choice([0.191, 0.209], 20), rng.uniform(0.01, 0.2, 20)],
        1,
    )
    X_WC = _camera()
    tracks = _tracks(post, post + rng.normal(0.0, 0.0005, post.shape), X_WC)
    covered = np.arange(14)
    xyz = tracks.xyz.copy()
    xyz[covered, 1:] *= 1.0 - 0.08 / np.linalg.norm(xyz[covered, 1:], axis=-1, keepdims=True)
    tracks = dataclasses.replace(tracks, xyz=xyz)
    q0 = {"joint_0_1": 0.3, "body_0": np.eye(4)}
    config = ReperceptionConfig(min_features=6)
    q1, details, _ = observe_change(model, q0, tracks, config)
    assert details["body_0"]["observed"] and details["body_0"]["features"] == 6

    def shift(X):  # how far the post's points move under the fitted pose change
        X = np.asarray(X)
        return np.abs(post @ X[:3, :3].T + X[:3, 3] - post).max()

    assert shift(q1["body_0"]) < 0.002
    fooled, _, _ = observe_change(model, q0, tracks, dataclasses.replace(config, depth_jump_m=0))
    assert shift(fooled["body_0"]) > 0.05
