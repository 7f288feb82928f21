"""Tests of monocular structure from motion: key frames, BA, EKF and the pipeline."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception import synthetic
from perception.registration import kabsch_similarity
from perception.sfm import (
    MonocularConfig,
    bundle_adjust,
    estimate_monocular_motion,
    rotation_only_residual,
    run_ekf,
    select_keyframes,
    triangulate,
)

K = np.array([[579.4, 0.0, 320.0], [0.0, 579.4, 240.0], [0.0, 0.0, 1.0]])


def _project(X, P):
    p = P @ X[:3, :3].T + X[:3, 3]
    return (p @ K.T)[:, :2] / p[:, 2:]


def _small_scene(rng, *, num_points=80, num_views=6):
    """A box of points 0.9 m in front of the camera rotating about its centre."""
    P = rng.uniform(-0.12, 0.12, size=(num_points, 3)) + [0.0, 0.0, 0.9]
    c = P.mean(axis=0)
    poses = []
    for v in range(num_views):
        R = Rotation.from_rotvec([0.0, 0.08 * v, 0.03 * v]).as_matrix()
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = c - R @ c + [0.01 * v, 0.0, 0.0]
        poses.append(X)
    return P, np.array(poses)


def _door(seed, *, num_frames=120, noise_px=0.5, bad_fraction=0.0):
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
        noise_px=noise_px,
        bad_fraction=bad_fraction,
        with_xyz=False,
    )


def test_keyframes_follow_the_mean_motion():
    m, num_t = 30, 50
    uv = np.zeros((m, num_t, 2))
    uv[:, :, 0] = np.arange(num_t)[None, :] * 1.0  # 1 px per frame
    valid = np.ones((m, num_t), bool)
    keys = select_keyframes(uv, valid, motion_px=10.0)
    np.testing.assert_array_equal(keys, [0, 10, 20, 30, 40, 49])
    keys = select_keyframes(uv, valid, motion_px=10.0, max_keyframes=3)
    np.testing.assert_array_equal(keys, [0, 20, 49])
    still = np.zeros_like(uv)
    np.testing.assert_array_equal(select_keyframes(still, valid), [0])
    with pytest.raises(ValueError, match="motion_px"):
        select_keyframes(uv, valid, motion_px=0.0)


def test_triangulate_is_exact_without_noise():
    rng = np.random.default_rng(0)
    P, poses = _small_scene(rng, num_points=5, num_views=3)
    for j in range(5):
        uv = np.array([_project(X, P[j : j + 1])[0] for X in poses])
        np.testing.assert_allclose(triangulate(K, poses, uv), P[j], atol=1e-9)


def test_bundle_adjustment_reduces_error_to_noise_level():
    rng = np.random.default_rng(1)
    P, poses = _small_scene(rng)
    sigma = 0.5
    vi, pi = np.meshgrid(np.arange(len(poses)), np.arange(len(P)), indexing="ij")
    vi, pi = vi.ravel(), pi.ravel()
    uv = np.concatenate([_project(X, P) for X in poses]) + rng.normal(0, sigma, (len(vi), 2))
    # Perturbed start: points by 1 cm, poses by ~1 degree and 1 cm.
    P0 = P + rng.normal(0, 0.01, P.shape)
    poses0 = poses.copy()
    for v in range(1, len(poses)):
        dR = Rotation.from_rotvec(rng.normal(0, 0.015, 3)).as_matrix()
        poses0[v, :3, :3] = dR @ poses[v, :3, :3]
        poses0[v, :3, 3] += rng.normal(0, 0.01, 3)
    mean_depth = P[:, 2].mean()
    ba = bundle_adjust(K, poses0, P0, vi, pi, uv, gauge_mean_depth=mean_depth)
    assert ba.initial_rms > 5.0
    # At the optimum the 2-D residual RMS is about sigma * sqrt(2) (less the fitted dofs).
    assert ba.final_rms < 1.1 * sigma * np.sqrt(2)
    assert ba.final_rms > 0.7 * sigma * np.sqrt(2)
    assert abs(ba.points[:, 2].mean() - mean_depth) < 1e-3  # the gauge holds
    err = np.linalg.norm(ba.points - P, axis=1)
    assert np.median(err) < 0.003


def test_bundle_adjustment_validation():
    P = np.zeros((3, 3))
    with pytest.raises(ValueError, match="poses"):
        bundle_adjust(K, np.eye(4), P, [0], [0], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="out of range"):
        bundle_adjust(K, np.eye(4)[None], P + [0, 0, 1], [1], [0], [[0.0, 0.0]])


def test_rotation_only_residual_sees_parallax():
    rng = np.random.default_rng(2)
    P, poses = _small_scene(rng, num_views=3)
    uv = np.stack([_project(X, P) for X in poses], axis=1)
    valid = np.ones(uv.shape[:2], bool)
    parallax = rotation_only_residual(K, uv, valid)
    assert np.isnan(parallax[0]) and parallax[2] > 3.0 and parallax[2] > parallax[1]
    valid = valid[:, :2]
    # A pure rotation about the camera centre has no parallax.
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec([0.0, 0.05, 0.0]).as_matrix()
    uv_rot = np.stack([_project(np.eye(4), P), _project(X, P)], axis=1)
    assert rotation_only_residual(K, uv_rot, valid)[1] < 1e-6


def test_ekf_tracks_true_motion_with_known_structure():
    seq = _door(0, num_frames=60)
    rows = np.flatnonzero(seq.labels == 1)
    tracks = seq.tracks
    P = seq.points_C[rows, 0]
    poses, share = run_ekf(
        K=tracks.K, points=P, uv=tracks.uv[rows], valid=tracks.valid[rows], t=tracks.t
    )
    truth = seq.body_poses_C[1] @ np.linalg.inv(seq.body_poses_C[1, 0])
    R_err = poses[:, :3, :3] @ np.swapaxes(truth[:, :3, :3], 1, 2)
    assert np.degrees(Rotation.from_matrix(R_err).magnitude()).max() < 0.3
    centre = P.mean(axis=0)
    moved = poses[:, :3, :3] @ centre + poses[:, :3, 3]
    true = truth[:, :3, :3] @ centre + truth[:, :3, 3]
    assert np.linalg.norm(moved - true, axis=1).max() < 0.003
    assert np.all(share > 0.95)


def test_monocular_structure_matches_truth_up_to_scale():
    seq = _door(1, bad_fraction=0.1)
    tracks = seq.tracks
    rows = np.flatnonzero(seq.source_body == 1)  # bad features included
    motion, info = estimate_monocular_motion(
        tracks.uv[rows], tracks.valid[rows], tracks.t, tracks.K, body=1, feature_rows=rows
    )
    assert motion.ok, motion.message
    assert not motion.scale_known
    assert len(info["keyframes"]) >= 3
    assert info["ba_final_rms"] < 1.0  # about the noise (0.5 px per axis)
    assert motion.points[:, 2].mean() == pytest.approx(1.0, abs=1e-3)  # the gauge
    good = seq.bad_kind[motion.feature_rows] == 0
    assert good.sum() >= 90
    true_points = seq.points_C[motion.feature_rows[good], 0]
    s, R, t = kabsch_similarity(motion.points[good], true_points)
    err = np.linalg.norm(s * motion.points[good] @ R.T + t - true_points, axis=1)
    assert np.mean(err) < 0.006 and np.percentile(err, 90) < 0.012  # door is 0.3 x 0.4 m
    # The motion: rotation errors small, the scaled centre trajectory close.
    truth = seq.body_poses_C[1] @ np.linalg.inv(seq.body_poses_C[1, 0])
    R_err = motion.poses[:, :3, :3] @ np.swapaxes(truth[:, :3, :3], 1, 2)
    assert np.degrees(Rotation.from_matrix(R_err).magnitude()).max() < 1.5
    # Most bad features are dropped.
    bad_total = np.sum(seq.bad_kind[rows] > 0)
    assert np.sum(~good) <= 0.5 * bad_total


def test_monocular_not_ok_cases():
    seq = _door(2, num_frames=40)
    tracks = seq.tracks
    door = np.flatnonzero(seq.labels == 1)
    few, _ = estimate_monocular_motion(
        tracks.uv[door[:20]],
        tracks.valid[door[:20]],
        tracks.t,
        tracks.K,
        body=1,
        feature_rows=door[:20],
    )
    assert not few.ok and "at least 25" in few.message
    frame = np.flatnonzero(seq.labels == 0)
    static, _ = estimate_monocular_motion(
        tracks.uv[frame], tracks.valid[frame], tracks.t, tracks.K, body=0, feature_rows=frame
    )
    # A static body: its motion is known (the identity), its depth is not observable;
    # its points lie on their viewing rays at depth 1 (the gauge) and reproject exactly.
    assert static.ok and static.message.startswith("static")
    assert not static.scale_known
    np.testing.assert_allclose(static.poses, np.tile(np.eye(4), (40, 1, 1)))
    np.testing.assert_allclose(static.points[:, 2], 1.0)
    rows = static.feature_rows
    uv0 = static.points @ tracks.K.T
    np.testing.assert_allclose(uv0[:, :2] / uv0[:, 2:], tracks.uv[rows, 0], atol=1e-9)


def test_monocular_validation():
    with pytest.raises(ValueError, match="uv"):
        estimate_monocular_motion(
            np.zeros((3, 4)),
            np.ones((3, 4), bool),
            np.arange(4.0),
            K,
            body=0,
            feature_rows=np.arange(3),
        )
    with pytest.raises(ValueError, match="t:"):
        estimate_monocular_motion(
            np.zeros((3, 4, 2)),
            np.ones((3, 4), bool),
            np.arange(3.0),
            K,
            body=0,
            feature_rows=np.arange(3),
        )
    with pytest.raises(ValueError, match="min_features"):
        MonocularConfig(min_features=0)
