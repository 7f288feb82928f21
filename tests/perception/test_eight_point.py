"""Tests of the batched normalized 8-point algorithm and the epipolar residuals."""

import numpy as np
import pytest

from perception.eight_point import (
    algebraic_residuals,
    eight_point,
    normalize_points,
    sampson_distances,
    sampson_inliers,
)

K = np.array([[580.0, 0.0, 320.0], [0.0, 580.0, 240.0], [0.0, 0.0, 1.0]])


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    S = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * S + (1 - np.cos(angle)) * S @ S


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _project(p):
    uvw = p @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def _scene(rng, n=60):
    """Points of a body in front of the camera and a known rigid motion p' = R p + t."""
    p = rng.uniform([-0.2, -0.15, 0.7], [0.2, 0.15, 1.1], size=(n, 3))
    R = _rotation([0.3, 1.0, 0.2], 0.25)
    t = np.array([0.08, -0.02, 0.05])
    x1 = _project(p)
    x2 = _project(p @ R.T + t)
    Kinv = np.linalg.inv(K)
    F_true = Kinv.T @ _skew(t) @ R @ Kinv
    return x1, x2, F_true / np.linalg.norm(F_true)


def _same_up_to_sign(A, B):
    return min(np.abs(A - B).max(), np.abs(A + B).max())


def test_normalization_centres_and_scales():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 640, size=(5, 8, 2))
    x_n, T = normalize_points(x)
    assert np.allclose(x_n.mean(axis=1), 0, atol=1e-12)
    assert np.allclose(np.linalg.norm(x_n, axis=2).mean(axis=1), np.sqrt(2))
    h = np.concatenate([x, np.ones((5, 8, 1))], axis=2)
    assert np.allclose(np.einsum("mij,mkj->mki", T, h)[..., :2], x_n)


def test_recovers_known_F_from_noise_free_correspondences():
    rng = np.random.default_rng(1)
    x1, x2, F_true = _scene(rng)
    # Many minimal samples at once, and the over-determined case.
    idx = np.stack([rng.choice(len(x1), 8, replace=False) for _ in range(50)])
    F = eight_point(x1[idx], x2[idx])
    assert F.shape == (50, 3, 3)
    assert max(_same_up_to_sign(Fi, F_true) for Fi in F) < 1e-6
    F_all = eight_point(x1, x2)
    assert _same_up_to_sign(F_all, F_true) < 1e-8
    # Rank 2 and unit norm.
    assert np.allclose(np.linalg.svd(F, compute_uv=False)[:, 2], 0, atol=1e-9)
    assert np.allclose(np.linalg.norm(F, axis=(1, 2)), 1)


def test_noisy_correspondences_give_small_sampson_distances():
    rng = np.random.default_rng(2)
    x1, x2, F_true = _scene(rng, n=200)
    x1n = x1 + rng.normal(0, 0.5, x1.shape)
    x2n = x2 + rng.normal(0, 0.5, x2.shape)
    F = eight_point(x1n, x2n)
    d_est = sampson_distances(F, x1n, x2n)
    d_true = sampson_distances(F_true, x1n, x2n)
    # The estimate explains the noisy data about as well as the true F (~0.5 px).
    assert np.median(d_est) < 1.0
    assert np.median(d_est) <= np.median(d_true) * 1.2
    # Minimal noisy samples: the median hypothesis still fits most points well.
    idx = np.stack([rng.choice(len(x1), 8, replace=False) for _ in range(200)])
    Fs = eight_point(x1n[idx], x2n[idx])
    inliers = (sampson_distances(Fs, x1n, x2n) < 1.5).mean(axis=1)
    assert np.median(inliers) > 0.5


def test_points_of_another_motion_have_large_residuals():
    rng = np.random.default_rng(3)
    x1, x2, F_true = _scene(rng)
    p = rng.uniform([-0.2, -0.15, 0.7], [0.2, 0.15, 1.1], size=(60, 3))
    y1 = _project(p)
    y2 = _project(p @ _rotation([1, 0, 0], -0.3).T + np.array([-0.1, 0.05, 0.0]))
    d = sampson_distances(F_true, y1, y2)
    assert np.median(d) > 5.0
    assert np.all(sampson_distances(F_true, x1, x2) < 1e-3)  # float32 rounding only


def test_float32_residuals_match_float64_and_algebraic_is_consistent():
    rng = np.random.default_rng(4)
    x1, x2, _ = _scene(rng)
    idx = np.stack([rng.choice(len(x1), 8, replace=False) for _ in range(30)])
    x2_noisy = x2 + rng.normal(0, 2.0, x2.shape)
    F = eight_point(x1[idx], x2_noisy[idx])
    d32 = sampson_distances(F, x1, x2_noisy, chunk=7)
    d64 = sampson_distances(F, x1, x2_noisy, dtype=np.float64)
    assert d32.dtype == np.float32
    assert np.allclose(d32, d64, rtol=1e-3, atol=1e-3)
    alg = algebraic_residuals(F, x1, x2_noisy, dtype=np.float64)
    h1 = np.c_[x1, np.ones(len(x1))]
    h2 = np.c_[x2_noisy, np.ones(len(x1))]
    assert np.allclose(alg[5], np.abs(np.einsum("ni,ij,nj->n", h2, F[5], h1)))


def test_degenerate_samples_do_not_raise():
    # Eight copies of one point: the 8x8 system is singular; eigh takes over.
    x = np.tile([[100.0, 200.0]], (2, 8, 1))
    x[1] += np.arange(16).reshape(8, 2)
    F = eight_point(x, x + 1.0)
    assert np.all(np.isfinite(F))


@pytest.mark.parametrize(
    ("x1", "x2", "match"),
    [
        (np.zeros((7, 2)), np.zeros((7, 2)), "K >= 8"),
        (np.zeros((8, 2)), np.zeros((9, 2)), "x2"),
        (np.full((8, 2), np.nan), np.zeros((8, 2)), "finite"),
        (np.zeros((8, 3)), np.zeros((8, 3)), "pixel positions"),
    ],
)
def test_bad_input_is_refused(x1, x2, match):
    with pytest.raises(ValueError, match=match):
        eight_point(x1, x2)


def test_inlier_test_matches_distances():
    rng = np.random.default_rng(5)
    x1, x2, _ = _scene(rng, n=100)
    x2 = x2 + rng.normal(0, 1.0, x2.shape)
    idx = np.stack([rng.choice(len(x1), 8, replace=False) for _ in range(40)])
    F = eight_point(x1[idx], x2[idx])
    d = sampson_distances(F, x1, x2, dtype=np.float64)
    inl = sampson_inliers(F, x1, x2, 1.5, chunk=9)
    near = np.abs(d - 1.5) < 1e-3  # float32 may round either way right at the threshold
    assert np.array_equal(inl[~near], (d <= 1.5)[~near])
    assert 0.05 < inl.mean() < 0.95
    with pytest.raises(ValueError, match="threshold"):
        sampson_inliers(F, x1, x2, 0.0)
