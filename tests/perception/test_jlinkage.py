"""Tests of J-Linkage: neighbour-biased sampling, preference sets, Jaccard clustering."""

import numpy as np
import pytest

from perception.jlinkage import (
    JLinkageConfig,
    jlinkage,
    jlinkage_cluster,
    preference_matrix,
    sample_minimal_sets,
)

K = np.array([[580.0, 0.0, 320.0], [0.0, 580.0, 240.0], [0.0, 0.0, 1.0]])


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    S = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * S + (1 - np.cos(angle)) * S @ S


def _project(p):
    uvw = p @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def _three_motions(rng, n=80, noise=0.5):
    """Three bodies moving differently, seen in two frames.

    (None is static: static points fit every skew-symmetric F, a 3-parameter
    family, which makes them attract moving points in J-Linkage; the
    fundamental-matrix predictor therefore takes static features out first.)
    """
    centres = [np.array([-0.25, 0.0, 1.0]), np.array([0.0, 0.05, 0.9]), np.array([0.25, 0.0, 1.1])]
    motions = [
        (_rotation([0, 0, 1], 0.2), np.array([0.0, -0.03, 0.02])),
        (_rotation([0, 1, 0.2], 0.3), np.array([0.03, 0.0, 0.04])),
        (_rotation([1, 0, 0], -0.25), np.array([-0.02, 0.04, 0.0])),
    ]
    x1, x2, labels = [], [], []
    for k, (c, (R, t)) in enumerate(zip(centres, motions, strict=True)):
        p = c + rng.uniform(-0.08, 0.08, size=(n, 3))
        q = (p - c) @ R.T + c + t
        x1.append(_project(p))
        x2.append(_project(q))
        labels.append(np.full(n, k))
    x1 = np.concatenate(x1) + rng.normal(0, noise, (3 * n, 2))
    x2 = np.concatenate(x2) + rng.normal(0, noise, (3 * n, 2))
    return x1, x2, np.concatenate(labels)


def test_samples_are_distinct_and_local():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 640, size=(300, 2))
    samples = sample_minimal_sets(x, 2000, rng, sigma_px=30.0)
    assert samples.shape == (2000, 8)
    s = np.sort(samples, axis=1)
    assert np.all(s[:, 1:] != s[:, :-1])
    # Neighbour bias: members lie much closer to the first feature than random pairs.
    d_sample = np.linalg.norm(x[samples[:, 1:]] - x[samples[:, :1]], axis=2).mean()
    d_random = np.linalg.norm(x[rng.integers(0, 300, 5000)] - x[rng.integers(0, 300, 5000)], axis=1)
    assert d_sample < 0.3 * d_random.mean()
    # The first feature is uniform: every feature starts some sample.
    assert np.unique(samples[:, 0]).size > 280
    # Reproducible from the generator state.
    a = sample_minimal_sets(x, 50, np.random.default_rng(5))
    b = sample_minimal_sets(x, 50, np.random.default_rng(5))
    assert np.array_equal(a, b)


def test_sampling_refuses_too_few_features():
    with pytest.raises(ValueError, match="at least 8"):
        sample_minimal_sets(np.zeros((7, 2)), 10, np.random.default_rng(0))


def test_jaccard_clustering_of_a_hand_made_preference_matrix():
    # Features 0-2 share hypotheses 0-1, features 3-4 share 2-3; feature 5
    # prefers nothing; feature 6 shares hypothesis 1 with 0-2 only partly.
    P = np.zeros((7, 5), dtype=bool)
    P[0:3, 0:2] = True
    P[3:5, 2:4] = True
    P[6, [1, 4]] = True
    labels = jlinkage_cluster(P)
    assert labels[0] == labels[1] == labels[2] == labels[6]  # overlap on hypothesis 1
    assert labels[3] == labels[4] != labels[0]
    assert labels[5] not in (labels[0], labels[3])
    assert labels[0] == 0  # largest cluster first
    # Disjoint preference sets never merge (distance exactly 1).
    assert np.unique(jlinkage_cluster(np.eye(4, dtype=bool))).size == 4


def test_jlinkage_separates_three_rigid_motions():
    rng = np.random.default_rng(1)
    x1, x2, truth = _three_motions(rng)
    result = jlinkage(x1, x2, config=JLinkageConfig(num_hypotheses=3000), rng=rng)
    assert result.preference.shape == (240, 3000)
    # Each true body lies (almost) entirely in one cluster, and the three differ.
    main = []
    for k in range(3):
        counts = np.bincount(result.labels[truth == k])
        main.append(int(np.argmax(counts)))
        assert counts.max() >= 0.95 * 80
    assert len(set(main)) == 3


def test_preference_matrix_marks_inliers_of_each_sample():
    rng = np.random.default_rng(2)
    x1, x2, truth = _three_motions(rng, noise=0.2)
    body1 = np.flatnonzero(truth == 1)
    samples = np.stack([rng.choice(body1, 8, replace=False) for _ in range(20)])
    pref, F = preference_matrix(x1, x2, samples, threshold_px=2.5)
    assert F.shape == (20, 3, 3)
    # Hypotheses from body 1 are preferred by (most of) body 1 and by few others.
    # (a minimal sample fits its own 8 points exactly but extrapolates with
    # errors of a few pixels, hence not all of body 1).
    assert pref[truth == 1].mean() > 0.6
    assert pref[truth == 2].mean() < 0.2
    assert pref[truth == 1].mean() > 4 * pref[truth != 1].mean()
    with pytest.raises(ValueError, match="samples"):
        preference_matrix(x1, x2, np.full((2, 8), 10_000))


def test_config_validation():
    with pytest.raises(ValueError, match="num_hypotheses"):
        JLinkageConfig(num_hypotheses=0)
    with pytest.raises(ValueError, match="threshold_px"):
        JLinkageConfig(threshold_px=-1.0)
