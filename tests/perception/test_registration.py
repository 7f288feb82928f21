"""Tests of closed-form and robust point-cloud registration."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception.registration import (
    kabsch,
    kabsch_similarity,
    register_trajectories,
    robust_kabsch,
    to_transform,
)


def _random_transform(rng):
    R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    t = rng.uniform(-0.5, 0.5, size=3)
    return R, t


def test_kabsch_recovers_known_transform():
    rng = np.random.default_rng(0)
    P = rng.uniform(-0.2, 0.2, size=(20, 3))
    R, t = _random_transform(rng)
    Q = P @ R.T + t
    R_est, t_est = kabsch(P, Q)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)
    assert np.linalg.det(R_est) == pytest.approx(1.0)


def test_kabsch_coplanar_points():
    rng = np.random.default_rng(1)
    P = np.c_[rng.uniform(-0.2, 0.2, size=(8, 2)), np.zeros(8)]
    R, t = _random_transform(rng)
    R_est, t_est = kabsch(P, P @ R.T + t)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)


def test_kabsch_reflection_is_fixed():
    # Coplanar points: the SVD can return a reflection that fits as well as the
    # rotation; the fix must return a proper rotation that maps P onto Q.
    rng = np.random.default_rng(2)
    P = np.c_[rng.uniform(-0.2, 0.2, size=(6, 2)), np.zeros(6)]
    R, t = _random_transform(rng)
    Q = P @ R.T + t
    R_est, t_est = kabsch(P, Q)
    assert np.linalg.det(R_est) == pytest.approx(1.0)
    np.testing.assert_allclose(P @ R_est.T + t_est, Q, atol=1e-10)


def test_reflection_case_three_d():
    rng = np.random.default_rng(3)
    P = rng.normal(size=(10, 3))
    Q = P * np.array([1.0, 1.0, -1.0])  # a pure reflection of a non-planar cloud
    R_est, _ = kabsch(P, Q)
    assert np.linalg.det(R_est) == pytest.approx(1.0)
    np.testing.assert_allclose(R_est @ R_est.T, np.eye(3), atol=1e-10)


def test_weights_ignore_zero_weight_points():
    rng = np.random.default_rng(4)
    P = rng.normal(size=(12, 3))
    R, t = _random_transform(rng)
    Q = P @ R.T + t
    Q[:3] += 5.0  # corrupt three points, give them zero weight
    w = np.ones(12)
    w[:3] = 0.0
    R_est, t_est = kabsch(P, Q, weights=w)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)


def test_similarity_recovers_scale():
    rng = np.random.default_rng(5)
    P = rng.normal(size=(15, 3))
    R, t = _random_transform(rng)
    Q = 2.5 * P @ R.T + t
    s, R_est, t_est = kabsch_similarity(P, Q)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)


@pytest.mark.parametrize(
    ("P", "Q", "match"),
    [
        (np.zeros((5, 2)), np.zeros((5, 2)), "P: expected shape"),
        (np.ones((5, 3)), np.ones((4, 3)), "Q: expected the shape"),
        (np.ones((2, 3)), np.ones((2, 3)), "at least 3 points"),
        (np.full((4, 3), np.nan), np.ones((4, 3)), "P: expected finite"),
        (np.ones((4, 3)), np.full((4, 3), np.nan), "Q: expected finite"),
        (np.outer(np.arange(5.0), [1.0, 2.0, 3.0]), np.ones((5, 3)), "collinear"),
    ],
)
def test_kabsch_validation(P, Q, match):
    with pytest.raises(ValueError, match=match):
        kabsch(P, Q)


def test_robust_kabsch_rejects_outliers():
    rng = np.random.default_rng(6)
    P = rng.uniform(-0.2, 0.2, size=(60, 3))
    R, t = _random_transform(rng)
    Q = P @ R.T + t + rng.normal(0, 0.001, size=P.shape)
    outliers = rng.choice(60, size=15, replace=False)
    Q[outliers] += rng.uniform(0.05, 0.2, size=(15, 3)) * rng.choice([-1, 1], size=(15, 3))
    plain_R, _ = kabsch(P, Q)
    res = robust_kabsch(P, Q, rng=np.random.default_rng(7), threshold=0.01)
    truth = np.ones(60, bool)
    truth[outliers] = False
    np.testing.assert_array_equal(res.inliers, truth)
    angle = Rotation.from_matrix(res.R @ R.T).magnitude()
    plain_angle = Rotation.from_matrix(plain_R @ R.T).magnitude()
    assert np.degrees(angle) < 0.5
    assert np.linalg.norm(res.t - t) < 0.003
    assert plain_angle > 3 * angle  # the plain fit is pulled away by the outliers
    assert res.rms < 0.003


def test_robust_kabsch_fails_clearly_without_consensus():
    rng = np.random.default_rng(8)
    P = rng.normal(size=(10, 3))
    Q = rng.normal(size=(10, 3))
    with pytest.raises(ValueError, match="no rigid transform"):
        robust_kabsch(P, Q, rng=rng, threshold=1e-4, min_inliers=6)
    with pytest.raises(ValueError, match="rng"):
        robust_kabsch(P, Q, rng=0)


def test_register_trajectories_with_missing_points():
    rng = np.random.default_rng(9)
    m, num_t = 30, 12
    P = rng.uniform(-0.1, 0.1, size=(m, 3)) + [0, 0, 0.8]
    truth = []
    traj = np.empty((m, num_t, 3))
    for k in range(num_t):
        R = Rotation.from_rotvec([0, 0.05 * k, 0.02 * k]).as_matrix()
        t = np.array([0.01 * k, 0.0, -0.005 * k])
        truth.append(to_transform(R, t))
        traj[:, k] = P @ R.T + t
    traj[rng.random((m, num_t)) < 0.2] = np.nan
    traj[:, 5] = np.nan
    traj[4:, 9] = np.nan  # only 4 points left in frame 9 -> NaN pose
    poses = register_trajectories(traj)
    assert np.all(np.isnan(poses[5])) and np.all(np.isnan(poses[9]))
    for k in set(range(num_t)) - {5, 9}:
        np.testing.assert_allclose(poses[k], truth[k], atol=1e-9)
    robust = register_trajectories(traj, robust=True, rng=np.random.default_rng(0))
    np.testing.assert_allclose(robust[0], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(robust[11], truth[11], atol=1e-9)


def test_register_trajectories_validation():
    with pytest.raises(ValueError, match="trajectories"):
        register_trajectories(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="min_points"):
        register_trajectories(np.zeros((4, 3, 3)), min_points=2)
    with pytest.raises(ValueError, match="rng"):
        register_trajectories(np.zeros((4, 3, 3)), robust=True)
    with pytest.raises(ValueError, match="reference_frame"):
        register_trajectories(np.zeros((4, 3, 3)), reference_frame=3)
