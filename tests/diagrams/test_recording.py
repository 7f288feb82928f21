"""Tests of diagrams/recording.py: scripted interactions with per-feature ground truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from diagrams.objects import BodyGroundTruth, JointGroundTruth, ObjectGroundTruth
from diagrams.recording import (
    Recording,
    ScriptedPush,
    default_pushes,
    push_direction,
    record_interaction,
)
from perception.evidence import FeatureTracks


def _joint(name, type_, parent, child, axis=(np.nan,) * 3, point=(np.nan,) * 3, q=np.nan):
    return JointGroundTruth(
        name=name,
        type=type_,
        drake_type=type_,
        parent=parent,
        child=child,
        axis_W=np.asarray(axis, float),
        point_W=np.asarray(point, float),
        lower=0.0,
        upper=1.5,
        q=q,
    )


def _body(name, index, fixed, p=(0, 0, 0)):
    X = np.eye(4)
    X[:3, 3] = p
    return BodyGroundTruth(name=name, model="m", body_index=index, X_WB=X, fixed_to_world=fixed)


def _truth():
    return ObjectGroundTruth(
        name="door",
        bodies=(_body("frame", 5, True), _body("panel", 6, False), _body("cube", 7, True)),
        joints=(
            _joint("hinge", "revolute", "frame", "panel", (0, 0, 1), (0.5, 0.1, 0), 0.0),
            _joint("cube_weld", "rigid", "world", "cube"),
        ),
    )


def _recording(num_t=5):
    """Three features per body; the panel turns, the frame and the cube stay."""
    truth = _truth()
    n = 9
    uv = np.random.default_rng(0).uniform(10, 100, size=(n, num_t, 2))
    tracks = FeatureTracks(
        ids=np.arange(n),
        uv=uv,
        valid=np.ones((n, num_t), bool),
        colors=np.zeros((n, num_t, 3), np.uint8),
        t=np.arange(num_t) / 30.0,
        K=np.array([[100.0, 0, 60], [0, 100.0, 40], [0, 0, 1]]),
        image_size=(120, 80),
    )
    true_label = np.array([5, 5, 5, 6, 6, 6, 7, 7, -1])
    label_track = np.repeat(true_label[:, None], num_t, axis=1)
    label_track[3, 1:] = 5  # feature 3 slid off the panel after the first frame
    label_track[4, 2] = -2  # feature 4 invalid in frame 2
    poses = np.tile(np.eye(4), (3, num_t, 1, 1))
    for t in range(num_t):
        a = 0.1 * t
        poses[1, t, :3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    return Recording(
        object_name="door",
        tracks=tracks,
        true_label=true_label,
        label_track=label_track,
        body_names=("frame", "panel", "cube"),
        body_indices=np.array([5, 6, 7]),
        body_fixed=np.array([True, False, True]),
        body_poses=poses,
        joint_names=("hinge", "cube_weld"),
        joint_q=np.stack([0.1 * np.arange(num_t), np.full(num_t, np.nan)]),
        truth=truth,
        truth_final=truth,
        pushes=({"joint": "hinge", "used": "force", "moved": "+22.9 deg"},),
        sim_time_s=1.0,
        wall_time_s=2.0,
    )


def test_default_pushes_work_each_joint_once():
    pushes = default_pushes(_truth())
    assert [p.joint for p in pushes] == ["hinge"]
    assert pushes[0].method == "auto"
    two = ObjectGroundTruth(
        name="elevator",
        bodies=(_body("frame", 1, True), _body("left", 2, False), _body("right", 3, False)),
        joints=(
            _joint("l", "prismatic", "frame", "left", (-1, 0, 0)),
            _joint("r", "prismatic", "frame", "right", (1, 0, 0)),
        ),
    )
    assert [(p.joint, p.method) for p in default_pushes(two)] == [("l", "auto"), ("r", "force")]
    # No one-dof joint: the free body is pushed.
    free = ObjectGroundTruth(
        name="shelf",
        bodies=(_body("bottom", 1, False),),
        joints=(_joint("bottom", "disconnected", "world", "bottom"),),
    )
    assert [p.joint for p in default_pushes(free)] == ["bottom"]


def test_push_direction_turns_a_door_about_its_hinge():
    truth = _truth()
    hinge = truth.joint("hinge")
    # Door panel from the hinge at x = 0.5 to x = 0.9, 0.2 m high, in the plane y = 0.1.
    xs, zs = np.meshgrid(np.linspace(0.5, 0.9, 21), np.linspace(0.0, 0.2, 11))
    pts = np.c_[xs.ravel(), np.full(xs.size, 0.1), zs.ravel()]
    d, p = push_direction(hinge, truth.body("panel"), pts)
    assert abs(p[0] - 0.9) < 1e-9  # farthest from the axis
    np.testing.assert_allclose(d, [0, 1, 0], atol=1e-9)  # q grows: +z rotation of +x
    at_top = dataclasses.replace(hinge, q=1.4)  # near the upper limit: turn back
    d, _ = push_direction(at_top, truth.body("panel"), pts)
    np.testing.assert_allclose(d, [0, -1, 0], atol=1e-9)
    d, _ = push_direction(at_top, truth.body("panel"), pts, toward=1)  # asked: on up
    np.testing.assert_allclose(d, [0, 1, 0], atol=1e-9)
    slide = _joint("s", "prismatic", "frame", "panel", (0, -1, 0), q=0.0)
    d, _ = push_direction(slide, truth.body("panel"), pts)
    np.testing.assert_allclose(d, [0, -1, 0], atol=1e-9)
    d, _ = push_direction(slide, truth.body("panel"), pts, toward=-1)
    np.testing.assert_allclose(d, [0, 1, 0], atol=1e-9)
    with pytest.raises(ValueError, match="toward"):
        push_direction(slide, truth.body("panel"), pts, toward=0.5)


def test_moving_groups_and_label_consistency():
    rec = _recording()
    groups = rec.moving_groups()
    assert groups[5] == groups[7] == groups[-1] == 0  # static frame, cube, background
    assert groups[6] == 1
    np.testing.assert_array_equal(rec.true_groups(), [0, 0, 0, 1, 1, 1, 0, 0, 0])
    c = rec.label_consistency()
    assert c[3] == pytest.approx(1 / 5)
    assert c[4] == 1.0 and c[0] == 1.0
    # A panel that does not move joins the static group.
    still = dataclasses.replace(rec, body_poses=np.tile(np.eye(4), (3, 5, 1, 1)))
    assert set(still.moving_groups().values()) == {0}


def test_save_and_load_round_trip(tmp_path):
    rec = _recording()
    path = rec.save(tmp_path / "door")
    assert path.suffix == ".npz" and path.with_suffix(".json").is_file()
    back = Recording.load(path)
    np.testing.assert_array_equal(back.tracks.uv, rec.tracks.uv)
    np.testing.assert_array_equal(back.label_track, rec.label_track)
    np.testing.assert_array_equal(back.body_poses, rec.body_poses)
    assert back.truth.joint("hinge").type == "revolute"
    np.testing.assert_array_equal(back.truth.joint("hinge").axis_W, [0, 0, 1])
    assert back.pushes == rec.pushes and back.body_names == rec.body_names
    with pytest.raises(ValueError, match="missing"):
        Recording.load(tmp_path / "nothing")


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="method"):
        ScriptedPush(joint="hinge", method="kick")
    with pytest.raises(ValueError, match="force_n"):
        ScriptedPush(joint="hinge", force_n=0.0)
    with pytest.raises(ValueError, match="width"):
        record_interaction("office_door", width=4)
    with pytest.raises(ValueError, match="track_from"):
        record_interaction("office_door", track_from="never")
    with pytest.raises(ValueError, match="label_track"):
        dataclasses.replace(_recording(), label_track=np.zeros((2, 2)))


def test_short_force_push_records_the_door_with_true_labels():
    """A small image and a 0.4 s scripted force on the office door's panel."""
    rec = record_interaction(
        "office_door",
        pushes=[ScriptedPush(joint="door_hinge", method="force", force_n=8.0, duration_s=0.4)],
        width=160,
        height=120,
        settle_s=0.1,
    )
    tracks = rec.tracks
    assert tracks.num_frames >= 15 and tracks.num_features >= 20
    assert tracks.xyz is not None and tracks.first_image is not None
    assert tracks.X_WC is not None
    labels = rec.truth.label_names()
    panel = rec.truth.body("door_panel").body_index
    assert set(np.unique(rec.true_label)) <= set(labels) | {-1}
    assert np.count_nonzero(rec.true_label == panel) >= 5
    k = rec.joint_names.index("door_hinge")
    assert rec.joint_q[k, -1] - rec.joint_q[k, 0] > np.radians(2)
    groups = rec.moving_groups()
    assert groups[panel] != 0 and groups[rec.truth.body("door_frame").body_index] == 0
    # Features on the panel move in the image; most keep their label over the frames.
    rows = np.flatnonzero(rec.true_label == panel)
    shift = np.linalg.norm(tracks.uv[rows, -1] - tracks.uv[rows, 0], axis=1)
    assert np.nanmedian(shift) > 0.5
    assert np.mean(rec.label_consistency() >= 0.9) > 0.8
    # Depth points of panel features lie near the panel's true pose.
    b = rec.body_names.index("door_panel")
    X_WB = rec.body_poses[b, 0]
    p_C = tracks.xyz[rows, 0]
    p_W = p_C @ tracks.X_WC[:3, :3].T + tracks.X_WC[:3, 3]
    p_B = (p_W - X_WB[:3, 3]) @ X_WB[:3, :3]
    assert np.nanmax(np.abs(p_B[:, 1])) < 0.05  # within the panel's thickness band
    assert "force" in rec.pushes[0]["used"]


@pytest.mark.slow
def test_arm_push_on_the_office_door_is_recorded_from_the_push_phase(tmp_path):
    """The arm pushes the door (aimed with ground truth); tracking starts at the push."""
    rec = record_interaction("office_door", width=160, height=120, settle_s=0.2)
    assert rec.pushes[0]["used"] == "arm-push", rec.pushes
    k = rec.joint_names.index("door_hinge")
    turn = np.degrees(np.nanmax(np.abs(rec.joint_q[k] - rec.joint_q[k, 0])))
    assert 10.0 < turn < 60.0  # about 40 degrees at most (the push is capped)
    # Tracking started in the push phase: the first frame is well after t = 0 (the approach).
    assert rec.tracks.t[0] > 1.0
    panel = rec.truth.body("door_panel").body_index
    # At 160x120, with the arm in front of the door, only a few features start on it.
    assert np.count_nonzero(rec.true_label == panel) >= 3
    assert rec.moving_groups()[panel] != 0
    back = Recording.load(rec.save(tmp_path / "door"))
    np.testing.assert_array_equal(back.true_label, rec.true_label)
    np.testing.assert_array_equal(back.joint_q, rec.joint_q)
