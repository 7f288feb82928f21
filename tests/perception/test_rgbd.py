"""Tests of the RGB-D shape-and-motion estimate on synthetic scenes with known motion."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception import synthetic
from perception.rgbd import RgbdConfig, drop_depth_jumps, estimate_rgbd_motion


def _door(seed, *, num_frames=80, depth_noise=0.002, bad_fraction=0.1):
    rng = np.random.default_rng(seed)
    scene = synthetic.door_scene(rng, features_per_body=120)
    motion = synthetic.random_motion(
        scene, rng, num_frames=num_frames, revolute_amplitude=(0.5, 0.7)
    )
    return synthetic.generate(
        scene,
        motion,
        synthetic.default_camera(),
        rng,
        noise_px=0.5,
        depth_noise_m=depth_noise,
        bad_fraction=bad_fraction,
    )


def _pose_errors(poses, truth, centre):
    """(rotation errors in degrees, errors in mm of the moved body centre) per frame."""
    rel = truth @ np.linalg.inv(truth[0])
    R_err = poses[:, :3, :3] @ np.swapaxes(rel[:, :3, :3], 1, 2)
    deg = np.degrees(Rotation.from_matrix(R_err).magnitude())
    moved = poses[:, :3, :3] @ centre + poses[:, :3, 3]
    true = rel[:, :3, :3] @ centre + rel[:, :3, 3]
    mm = 1000 * np.linalg.norm(moved - true, axis=1)
    return deg, mm


def test_rgbd_poses_match_truth_with_noise_and_outliers():
    seq = _door(0)
    tracks = seq.tracks
    rows = np.flatnonzero(seq.source_body == 1)  # the door, bad features included
    xyz = np.array(tracks.xyz[rows])
    # 10% outlier observations on top: depth jumps as at silhouettes.
    rng = np.random.default_rng(1)
    jump = rng.random(xyz.shape[:2]) < 0.1
    xyz[jump] *= rng.uniform(1.1, 1.4, size=(jump.sum(), 1))
    motion = estimate_rgbd_motion(
        xyz, tracks.valid[rows], body=1, feature_rows=rows, rng=np.random.default_rng(2)
    )
    assert motion.ok and motion.scale_known
    centre = seq.points_C[rows, 0].mean(axis=0)
    deg, mm = _pose_errors(motion.poses, seq.body_poses_C[1], centre)
    assert np.all(np.isfinite(deg))
    assert np.max(deg) < 0.8 and np.mean(deg) < 0.3, (np.max(deg), np.mean(deg))
    assert np.mean(mm) < 2.0 and np.max(mm) < 5.0, (np.mean(mm), np.max(mm))
    # Shape: refined first-frame points within a few mm of the truth.
    err = np.linalg.norm(motion.points - seq.points_C[motion.feature_rows, 0], axis=1)
    good = seq.bad_kind[motion.feature_rows] == 0
    assert np.median(err[good]) < 0.002
    # Features that jumped to the other body early are dropped.
    kept = set(motion.feature_rows.tolist())
    assert len(kept) >= 0.7 * len(rows)


def test_rgbd_static_body_is_identity():
    seq = _door(3, num_frames=30, bad_fraction=0.0)
    rows = np.flatnonzero(seq.labels == 0)  # the static frame
    motion = estimate_rgbd_motion(
        seq.tracks.xyz[rows],
        seq.tracks.valid[rows],
        body=0,
        feature_rows=rows,
        rng=np.random.default_rng(0),
    )
    assert motion.ok
    deg, mm = _pose_errors(
        motion.poses, np.tile(np.eye(4), (30, 1, 1)), seq.points_C[rows, 0].mean(axis=0)
    )
    assert np.max(deg) < 0.2 and np.max(mm) < 1.0


def test_rgbd_too_few_features_is_not_ok():
    seq = _door(4, num_frames=10, bad_fraction=0.0)
    rows = np.flatnonzero(seq.labels == 1)[:5]
    motion = estimate_rgbd_motion(
        seq.tracks.xyz[rows],
        seq.tracks.valid[rows],
        body=1,
        feature_rows=rows,
        rng=np.random.default_rng(0),
    )
    assert not motion.ok
    assert "at least 6" in motion.message
    assert np.all(np.isnan(motion.poses))


def test_rgbd_frames_without_enough_points_get_nan_poses():
    seq = _door(5, num_frames=20, bad_fraction=0.0)
    rows = np.flatnonzero(seq.labels == 1)
    valid = np.array(seq.tracks.valid[rows])
    valid[3:, 7] = False  # only 3 features left in frame 7
    motion = estimate_rgbd_motion(
        seq.tracks.xyz[rows], valid, body=1, feature_rows=rows, rng=np.random.default_rng(0)
    )
    assert motion.ok
    assert np.all(np.isnan(motion.poses[7]))
    assert np.all(np.isfinite(motion.poses[8]))
    assert "no pose in 1 of 20 frames" in motion.message


def test_rgbd_validation():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="xyz"):
        estimate_rgbd_motion(
            np.zeros((4, 3)), np.ones((4, 3), bool), body=0, feature_rows=np.arange(4), rng=rng
        )
    with pytest.raises(ValueError, match="valid"):
        estimate_rgbd_motion(
            np.zeros((4, 3, 3)), np.ones((4, 2), bool), body=0, feature_rows=np.arange(4), rng=rng
        )
    with pytest.raises(ValueError, match="rng"):
        estimate_rgbd_motion(
            np.zeros((4, 3, 3)), np.ones((4, 3), bool), body=0, feature_rows=np.arange(4), rng=1
        )
    with pytest.raises(ValueError, match="inlier_threshold"):
        RgbdConfig(inlier_threshold=0.0)
    with pytest.raises(ValueError, match="depth_jump_m"):
        RgbdConfig(depth_jump_m=-0.01)
    assert RgbdConfig().depth_jump_m == 0.01  # on by default (session 12)


def _door_tracks(seed):
    rng = np.random.default_rng(seed)
    scene = synthetic.door_scene(rng, features_per_body=60)
    frames = 30
    motion = synthetic.SyntheticMotion(
        t=np.arange(frames) / 30.0, q={"hinge": np.linspace(0.0, 0.5, frames)}
    )
    return synthetic.generate(
        scene,
        motion,
        synthetic.default_camera(),
        rng,
        noise_px=0.5,
        depth_noise_m=0.001,
        with_xyz=True,
    )


def test_drop_depth_jumps_ends_the_3d_track_of_a_covered_feature():
    seq = _door_tracks(3)
    tracks = seq.tracks
    # Nothing jumps in a smooth door turn (1 mm depth noise): the same tracks come back.
    assert drop_depth_jumps(tracks) is tracks
    # Ten frame features are covered at frame 12: their points jump 2 cm towards the
    # camera (onto the occluder) while the image position stays.
    xyz = np.array(tracks.xyz)
    covered = np.flatnonzero(seq.labels == 0)[:10]
    ray = xyz[covered, 12:] / np.linalg.norm(xyz[covered, 12:], axis=-1, keepdims=True)
    xyz[covered, 12:] -= 0.02 * ray
    jumped = dataclasses.replace(tracks, xyz=xyz)
    out = drop_depth_jumps(jumped)
    assert np.all(np.isnan(out.xyz[covered, 12:]))
    assert np.all(np.isfinite(out.xyz[covered, :12]))
    others = np.setdiff1d(np.arange(tracks.num_features), covered)
    assert np.array_equal(out.xyz[others], jumped.xyz[others], equal_nan=True)
    assert np.array_equal(out.uv, jumped.uv, equal_nan=True)  # the image tracks stay
    # A threshold above the jump keeps them.
    assert drop_depth_jumps(jumped, max_step_m=0.03) is jumped
    # Without depth nothing to do; bad parameters are refused.
    no_depth = dataclasses.replace(tracks, xyz=None)
    assert drop_depth_jumps(no_depth) is no_depth
    for kw in ({"max_step_m": 0.0}, {"ratio": float("nan")}):
        with pytest.raises(ValueError):
            drop_depth_jumps(tracks, **kw)
