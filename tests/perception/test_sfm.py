"""Tests of monocular structure from motion: key frames, BA, EKF and the pipeline."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception import synthetic
from perception.evidence import BodyMotion
from perception.registration import kabsch_similarity
from perception.sfm import (
    MonocularConfig,
    bundle_adjust,
    estimate_monocular_motion,
    fit_one_dof_motion,
    refine_one_dof,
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


def _one_dof_tracks(rng, kind, *, num_frames=40, noise_px=0.2, angle_deg=15.0):
    """A thin panel ~1 m away moving a few pixels: turned ``angle_deg`` about a hinge seen
    nearly edge-on, or slid 6 cm sideways and away; its image tracks with noise."""
    P = np.c_[
        rng.uniform(-0.1, 0.1, 60), rng.uniform(-0.15, 0.05, 60), rng.uniform(-0.02, 0.02, 60)
    ]
    P = P + [0.05, 0.0, 1.0]
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, num_frames))
    if kind == "revolute":
        axis = np.array([0.0, 1.0, 0.3]) / np.linalg.norm([0.0, 1.0, 0.3])
        hinge = np.array([-0.05, 0.0, 1.0])
        q = np.deg2rad(angle_deg) * s
    else:
        axis = np.array([1.0, 0.0, 0.6]) / np.linalg.norm([1.0, 0.0, 0.6])
        hinge = None
        q = 0.06 * s
    poses = np.tile(np.eye(4), (num_frames, 1, 1))
    for t in range(num_frames):
        if kind == "revolute":
            R = Rotation.from_rotvec(q[t] * axis).as_matrix()
            poses[t, :3, :3] = R
            poses[t, :3, 3] = hinge - R @ hinge
        else:
            poses[t, :3, 3] = q[t] * axis
    uv = np.stack([_project(X, P) for X in poses], axis=1)
    uv = uv + rng.normal(0.0, noise_px, uv.shape)
    uv[:, 0] = np.stack([_project(np.eye(4), P)], axis=1)[:, 0]
    return P, poses, uv, np.ones(uv.shape[:2], bool), axis, q


def test_a_short_push_gets_enough_key_frames():
    # A hinge turned 40 degrees nearly edge-on moves its panel ~15 px: the recorded
    # pushes move links 15-50 px, and 3 key frames (10 px) left the bundle adjustment of
    # a door in the depth-relief ambiguity; the default threshold (5 px) gives more.
    rng = np.random.default_rng(5)
    P, poses, uv, valid, axis, q = _one_dof_tracks(rng, "revolute", angle_deg=40.0)
    assert 12.0 < np.mean(np.linalg.norm(uv[:, -1] - uv[:, 0], axis=1)) < 18.0
    assert MonocularConfig().keyframe_motion_px == 5.0
    assert len(select_keyframes(uv, valid, motion_px=MonocularConfig().keyframe_motion_px)) >= 4
    t = np.arange(uv.shape[1]) / 30.0
    motion, _ = estimate_monocular_motion(uv, valid, t, K, body=1, feature_rows=np.arange(len(P)))
    assert motion.ok, motion.message
    assert int(motion.message.split(" key frames")[0].split()[-1]) >= 4, motion.message


@pytest.mark.parametrize("kind", ["revolute", "prismatic"])
def test_one_dof_fit_recovers_axis_and_coordinate(kind):
    rng = np.random.default_rng(3)
    P, poses, uv, valid, axis, q = _one_dof_tracks(rng, kind)
    # Started 10 degrees off, flat depths, the coordinate scaled by 0.7.
    a0 = Rotation.from_rotvec([0.0, 0.0, np.deg2rad(10.0)]).apply(axis)
    point = np.array([-0.05, 0.0, 1.0]) + [0.02, 0.0, 0.0] if kind == "revolute" else None
    fit = fit_one_dof_motion(
        K,
        uv,
        valid,
        kind=kind,
        depths=np.ones(len(P)),
        axis=a0,
        point=point,
        q=0.7 * q,
        max_nfev=200,
    )
    assert fit.kind == kind
    assert fit.median_feature_rms_px < 0.4  # about the noise (0.2 px per axis)
    assert np.degrees(np.arccos(min(1.0, abs(fit.axis @ axis)))) < 3.0
    assert np.mean(fit.points[:, 2]) == pytest.approx(1.0)  # the gauge
    scale = np.mean(P[:, 2])
    sign = np.sign(fit.axis @ axis)
    expected = q if kind == "revolute" else q / scale
    np.testing.assert_allclose(sign * fit.q, expected, atol=0.02 if kind == "revolute" else 0.004)
    with pytest.raises(ValueError, match="kind"):
        fit_one_dof_motion(K, uv, valid, kind="screw", depths=np.ones(len(P)), axis=axis)
    with pytest.raises(ValueError, match="depths"):
        fit_one_dof_motion(K, uv, valid, kind=kind, depths=-np.ones(len(P)), axis=axis)


@pytest.mark.parametrize("kind", ["revolute", "prismatic"])
def test_refine_one_dof_chooses_the_true_model(kind):
    rng = np.random.default_rng(5)
    P, poses, uv, valid, axis, q = _one_dof_tracks(rng, kind)
    rows = np.arange(len(P))
    t = np.arange(uv.shape[1]) / 30.0
    free, _ = estimate_monocular_motion(uv, valid, t, K, body=1, feature_rows=rows)
    config = MonocularConfig(one_dof_nfev=60)
    refined, info = refine_one_dof(uv, valid, t, K, free, body=1, feature_rows=rows, config=config)
    assert info["one_dof"] == kind, (info, refined.message)
    assert isinstance(refined, BodyMotion) and refined.ok and not refined.scale_known
    assert refined.message.startswith(f"one-dof ({kind})")
    # The refined poses move the points like the truth (up to the gauge scale).
    s = np.mean(P[:, 2]) / np.mean(refined.points[:, 2])
    traj = refined.trajectory() * s
    true = np.einsum("tij,mj->mti", poses[:, :3, :3], P) + poses[:, :3, 3][None]
    assert np.median(np.linalg.norm(traj - true, axis=2)) < 0.01


@pytest.mark.slow
def test_refine_one_dof_keeps_a_tumbling_body_free():
    # A body that turns about a changing axis while it slides fits neither model.
    rng = np.random.default_rng(8)
    P = rng.uniform(-0.1, 0.1, (60, 3)) + [0.0, 0.0, 0.9]
    c = P.mean(axis=0)
    num_t = 40
    poses = np.tile(np.eye(4), (num_t, 1, 1))
    for k in range(num_t):
        s = k / (num_t - 1)
        R = Rotation.from_rotvec([0.4 * s, 0.5 * np.sin(3 * s), 0.3 * s**2]).as_matrix()
        poses[k, :3, :3] = R
        poses[k, :3, 3] = c - R @ c + [0.08 * s, 0.03 * s**2, 0.05 * s]
    uv = np.stack([_project(X, P) for X in poses], axis=1) + rng.normal(0, 0.2, (60, num_t, 2))
    uv[:, 0] = _project(np.eye(4), P)
    valid = np.ones((60, num_t), bool)
    t = np.arange(num_t) / 30.0
    rows = np.arange(60)
    free, _ = estimate_monocular_motion(uv, valid, t, K, body=2, feature_rows=rows)
    assert free.ok, free.message
    refined, info = refine_one_dof(uv, valid, t, K, free, body=2, feature_rows=rows)
    assert info["one_dof"] is None and refined is free
