"""Tests of the shape-and-motion dispatcher over both modes."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception import synthetic
from perception.evidence import BodyMotions, Segmentation
from perception.kinematics import analyze_kinematic_structure
from perception.sfm import MonocularConfig
from perception.shape_motion import ShapeMotionConfig, estimate_shape_and_motion


@pytest.fixture(scope="module")
def door():
    rng = np.random.default_rng(7)
    scene = synthetic.door_scene(rng, features_per_body=100)
    motion = synthetic.random_motion(scene, rng, num_frames=60, revolute_amplitude=(0.5, 0.7))
    return synthetic.generate(
        scene, motion, synthetic.default_camera(), rng, noise_px=0.5, depth_noise_m=0.001
    )


def _segmentation(seq):
    return Segmentation(feature_ids=seq.tracks.ids, labels=seq.labels, num_bodies=seq.num_bodies)


def _rotation_errors_deg(motion, truth):
    rel = truth @ np.linalg.inv(truth[0])
    R_err = motion.poses[:, :3, :3] @ np.swapaxes(rel[:, :3, :3], 1, 2)
    return np.degrees(Rotation.from_matrix(R_err).magnitude())


def test_rgbd_mode_gives_every_body(door):
    out = estimate_shape_and_motion(door.tracks, _segmentation(door), mode="rgbd")
    assert isinstance(out, BodyMotions)
    assert out.mode == "rgbd" and len(out.bodies) == 2
    np.testing.assert_array_equal(out.t, door.tracks.t)
    for b, motion in enumerate(out.bodies):
        assert motion.body == b and motion.ok and motion.scale_known
        assert set(motion.feature_rows) <= set(np.flatnonzero(door.labels == b))
        assert _rotation_errors_deg(motion, door.body_poses_C[b]).max() < 0.5
    # The trajectories of the door's features match the truth.
    door_motion = out.bodies[1]
    traj = door_motion.trajectory()
    truth = door.points_C[door_motion.feature_rows]
    assert np.median(np.linalg.norm(traj - truth, axis=2)) < 0.002


@pytest.fixture(scope="module")
def door_monocular(door):
    # A smaller budget for the one-dof refinement keeps the test fast (the synthetic
    # door's motion is large and clean: it converges well within it).
    config = ShapeMotionConfig(monocular=MonocularConfig(one_dof_nfev=40))
    return estimate_shape_and_motion(
        door.tracks, _segmentation(door), mode="monocular", config=config
    )


def test_monocular_mode(door, door_monocular):
    out = door_monocular
    assert out.mode == "monocular"
    frame, moving = out.bodies
    # The static frame: identity motion, points on their rays (depth not observable).
    assert frame.ok and frame.message.startswith("static") and not frame.scale_known
    np.testing.assert_allclose(frame.poses, np.eye(4)[None].repeat(len(out.t), axis=0))
    assert moving.ok and not moving.scale_known
    assert _rotation_errors_deg(moving, door.body_poses_C[1]).max() < 1.5


def test_monocular_door_hinge_to_the_static_frame(door_monocular):
    # The static frame's identity motion is what the hinge needs: a revolute joint to it,
    # fitted with k = 1 (the relative scale to a body of unobservable depth is not searched).
    out = door_monocular
    # The door's motion relative to the static camera was refitted with one degree of
    # freedom (the revolute model explains the tracks).
    assert out.bodies[1].message.startswith("one-dof (revolute)"), out.bodies[1].message
    est = analyze_kinematic_structure(out)
    model = est.model
    assert model.ok, model.message
    assert not model.scale_known
    (joint,) = [j for j in model.joints if j.child == 1]
    assert joint.parent == 0 and joint.type == "revolute", est.pair_fits[(0, 1)].message
    assert est.pair_fits[(0, 1)].relative_scale == 1.0
    assert model.body(0).static and not model.body(1).static


def test_rows_follow_ids_not_positions(door):
    # A segmentation listing the features in another order must give the same rows.
    seg = _segmentation(door)
    order = np.random.default_rng(0).permutation(len(seg.feature_ids))
    shuffled = Segmentation(
        feature_ids=seg.feature_ids[order], labels=seg.labels[order], num_bodies=seg.num_bodies
    )
    a = estimate_shape_and_motion(door.tracks, seg, mode="rgbd")
    b = estimate_shape_and_motion(door.tracks, shuffled, mode="rgbd")
    for ma, mb in zip(a.bodies, b.bodies, strict=True):
        assert set(ma.feature_rows) == set(mb.feature_rows)
        np.testing.assert_allclose(ma.poses, mb.poses, atol=1e-9)


def test_too_little_evidence_is_not_an_exception(door):
    labels = np.array(door.labels)
    labels[np.flatnonzero(labels == 1)[10:]] = -1  # the door keeps 10 features
    seg = Segmentation(feature_ids=door.tracks.ids, labels=labels, num_bodies=2)
    out = estimate_shape_and_motion(door.tracks, seg, mode="monocular")
    assert not out.bodies[1].ok and "at least 25" in out.bodies[1].message
    bad = Segmentation(
        feature_ids=door.tracks.ids, labels=door.labels, num_bodies=2, ok=False, message="few"
    )
    out = estimate_shape_and_motion(door.tracks, bad, mode="rgbd")
    assert all(not m.ok and "few" in m.message for m in out.bodies)


def test_malformed_input_raises(door):
    seg = _segmentation(door)
    with pytest.raises(ValueError, match="mode"):
        estimate_shape_and_motion(door.tracks, seg, mode="stereo")
    no_depth = dataclasses.replace(door.tracks, xyz=None)
    with pytest.raises(ValueError, match="xyz"):
        estimate_shape_and_motion(no_depth, seg, mode="rgbd")
    foreign = Segmentation(
        feature_ids=seg.feature_ids + 10_000, labels=seg.labels, num_bodies=seg.num_bodies
    )
    with pytest.raises(ValueError, match="not in tracks.ids"):
        estimate_shape_and_motion(door.tracks, foreign)
    with pytest.raises(ValueError, match="config"):
        estimate_shape_and_motion(door.tracks, seg, config={"seed": 1})
    assert isinstance(ShapeMotionConfig().seed, int)


def test_rgbd_features_a_moving_body_covers_do_not_drag_their_body(door):
    """Most of the frame's features are covered, a few a frame over frames 20-25, by a
    body sliding in front: each one's depth jumps 2 cm towards the camera and its 3-D point
    then slides with the occluder (LK holds the image position, as on the cupboard's frame
    under its sliding door). Their 3-D tracks end at the jump, so the frame's pose stays
    right with ``depth_jump_m`` set (the default)."""
    tracks = door.tracks
    xyz = np.array(tracks.xyz)
    frame = np.flatnonzero(door.labels == 0)
    covered = frame[: int(0.7 * len(frame))]
    for k, i in enumerate(covered):
        t0 = 20 + (6 * k) // len(covered)
        ray = xyz[i, t0:] / np.linalg.norm(xyz[i, t0:], axis=-1, keepdims=True)
        slide = np.arange(t0 - 20, xyz.shape[1] - 20)[:, None] * np.array([0.002, 0.0, 0.0])
        xyz[i, t0:] = xyz[i, t0:] - 0.02 * ray + slide
    jumped = dataclasses.replace(tracks, xyz=xyz)
    truth = door.body_poses_C[0] @ np.linalg.inv(door.body_poses_C[0][0])
    p0 = door.points_C[frame, 0]

    def point_error(config):
        """The largest RMS error (m), over the frames, of the frame's points moved by its
        estimated pose against their true positions."""
        out = estimate_shape_and_motion(jumped, _segmentation(door), mode="rgbd", config=config)
        poses = out.bodies[0].poses

        def moved(X):
            return np.einsum("tij,mj->tmi", X[:, :3, :3], p0) + X[:, None, :3, 3]

        err = np.linalg.norm(moved(poses) - moved(truth), axis=2)
        return np.nanmax(np.sqrt(np.mean(err**2, axis=1)))

    assert ShapeMotionConfig().rgbd.depth_jump_m == 0.01
    assert point_error(ShapeMotionConfig()) < 0.002
    # Without the rule the covered majority drags the frame's pose away.
    off = ShapeMotionConfig(rgbd=dataclasses.replace(ShapeMotionConfig().rgbd, depth_jump_m=0.0))
    assert point_error(off) > 0.01


def test_rgbd_a_body_moving_fast_towards_the_camera_keeps_its_depth():
    """A whole body stepping 2 cm a frame along the viewing rays (a drawer pulled out fast)
    is not "covered": the jump test is relative to the body's own step."""
    from perception.rgbd import drop_body_depth_jumps

    rng = np.random.default_rng(3)
    p0 = rng.uniform([-0.1, -0.1, 0.9], [0.1, 0.1, 1.0], size=(30, 3))
    t = np.arange(12)
    xyz = p0[:, None, :] - 0.02 * t[None, :, None] * np.array([0.0, 0.0, 1.0])
    valid = np.ones(xyz.shape[:2], dtype=bool)
    kept = drop_body_depth_jumps(xyz, valid)
    assert np.all(np.isfinite(kept))
    # A feature whose depth jumps 3 cm on its own (covered) is cut from the jump on.
    xyz[4, 6:, 2] -= 0.03
    cut = drop_body_depth_jumps(xyz, valid)
    assert np.all(np.isnan(cut[4, 6:])) and np.all(np.isfinite(cut[4, :6]))
    assert np.all(np.isfinite(np.delete(cut, 4, axis=0)))
    with pytest.raises(ValueError, match="max_step_m"):
        drop_body_depth_jumps(xyz, valid, max_step_m=0.0)


def test_rgbd_features_cut_before_their_body_moved_are_left_out():
    """The drawers task: features of the bottom drawer's front, covered by the top drawer
    as it is pulled out, were carried along by LK; cut at their depth jump, what is left of
    their tracks is still (the drawer had hardly moved), so they fitted the drawer and
    stretched its box down to the cabinet. They are left out; a still body's covered
    features stay."""
    from perception.rgbd import (
        RgbdConfig,
        drop_body_depth_jumps,
        estimate_rgbd_motion,
        forget_unwitnessed_cuts,
    )

    rng = np.random.default_rng(2)
    T = 12
    drawer = rng.uniform([-0.1, -0.05, 0.9], [0.1, 0.05, 1.0], size=(30, 3))
    step = np.array([0.003, 0.0, 0.0])  # 3 mm a frame
    xyz = drawer[:, None, :] + np.arange(T)[None, :, None] * step
    behind = rng.uniform([-0.1, 0.06, 0.95], [0.1, 0.1, 1.0], size=(5, 3))
    carried = np.repeat(behind[:, None, :], T, axis=1)
    ray = behind / np.linalg.norm(behind, axis=1, keepdims=True)
    carried[:, 3:] += -0.03 * ray[:, None, :] + np.arange(T - 3)[None, :, None] * step
    xyz = np.concatenate([xyz, carried]) + rng.normal(0, 0.0005, (35, T, 3))
    valid = np.ones((35, T), dtype=bool)
    rows = np.arange(35)
    config = RgbdConfig(depth_jump_m=0.01)
    cut = drop_body_depth_jumps(xyz, valid, max_step_m=0.01)
    assert np.all(np.isnan(cut[30:, 3:])) and np.all(np.isfinite(cut[:30]))
    kw = dict(body=0, feature_rows=rows, config=config)
    motion = estimate_rgbd_motion(cut, valid, rng=np.random.default_rng(0), **kw)
    assert set(range(30, 35)) <= set(motion.feature_rows.tolist())  # they fit, still
    kept = forget_unwitnessed_cuts(motion, rows, xyz, cut, valid, threshold=0.01)
    assert kept.feature_rows.tolist() == list(range(30))
    assert kept.points == pytest.approx(motion.points[:30])
    # A still body whose features were covered keeps them.
    still = np.concatenate([np.repeat(drawer[:, None, :], T, axis=1), carried])
    still[30:, 3:] -= np.arange(T - 3)[None, :, None] * step  # covered, not carried
    cut = drop_body_depth_jumps(still, valid, max_step_m=0.01)
    motion = estimate_rgbd_motion(cut, valid, rng=np.random.default_rng(0), **kw)
    kept = forget_unwitnessed_cuts(motion, rows, still, cut, valid, threshold=0.01)
    assert kept.feature_rows.tolist() == motion.feature_rows.tolist()
    assert len(kept.feature_rows) == 35
