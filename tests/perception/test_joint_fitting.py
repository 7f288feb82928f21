"""Tests of perception/joint_fitting.py on synthetic 3-D point trajectories with known joints.

Run as a script (``python -m tests.perception.test_joint_fitting``) to print the accuracy
table over random trials per joint type.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pytest

from perception.evidence import BodyMotion
from perception.joint_fitting import (
    JointFittingConfig,
    body_poses,
    fit_joint,
    fit_joint_from_motions,
    merge_confidences,
    prismatic_confidence,
    relative_trajectories,
    revolute_confidence,
    rigid_confidence,
)

# --------------------------------------------------------------------------------------
# Synthetic articulated pairs (shared with the other tests of this package).
# --------------------------------------------------------------------------------------


def rotation(axis, angle) -> np.ndarray:
    """Rodrigues rotation matrix about ``axis`` by ``angle`` radians."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def transform(R=None, p=None) -> np.ndarray:
    X = np.eye(4)
    if R is not None:
        X[:3, :3] = R
    if p is not None:
        X[:3, 3] = p
    return X


def random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def box_cloud(rng, n, centre, size) -> np.ndarray:
    """``n`` points on the surface of a random-oriented box of ``size`` (3,) at ``centre``."""
    R = rotation(random_unit(rng), rng.uniform(0, np.pi))
    face = rng.integers(0, 3, size=n)
    p = rng.uniform(-0.5, 0.5, size=(n, 3)) * size
    side = rng.choice([-0.5, 0.5], size=n)
    p[np.arange(n), face] = side * np.asarray(size)[face]
    return p @ R.T + centre


@dataclass
class Pair:
    traj1: np.ndarray  # (M1, T, 3)
    traj2: np.ndarray  # (M2, T, 3)
    kind: str
    axis: np.ndarray  # (3,) NaN for rigid / free
    point: np.ndarray  # (3,) NaN unless revolute
    q: np.ndarray  # (T,) joint coordinate (NaN for rigid / free)
    X1: np.ndarray  # (T, 4, 4) motion of B1
    J: np.ndarray  # (T, 4, 4) relative motion of B2 in B1's first frame


def make_pair(
    kind: str,
    rng: np.random.Generator,
    *,
    num_frames: int = 60,
    n1: int = 40,
    n2: int = 40,
    noise: float = 0.001,
    outliers: float = 0.0,
    static_base: bool | None = None,
    base_angle_deg: tuple[float, float] = (5.0, 20.0),
) -> Pair:
    """Two bodies (camera-frame coordinates, metres) joined by ``kind``.

    ``kind`` is "revolute" (random axis direction through a point beside B2, 30-90 deg),
    "prismatic" (random direction, 8-20 cm), "rigid" or "free" (a random 6-DOF relative
    motion). B1 is either static or moves by a random smooth rigid motion (the object is
    pushed as a whole). ``outliers`` replaces that share of each body's features with
    trajectories that wander independently.
    """
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, num_frames))  # smooth 0 -> 1
    c1 = np.array([0.0, 0.0, 0.8]) + rng.uniform(-0.1, 0.1, 3)
    p1 = box_cloud(rng, n1, c1, rng.uniform([0.12, 0.12, 0.02], [0.3, 0.3, 0.15]))
    c2 = c1 + random_unit(rng) * 0.2
    p2 = box_cloud(rng, n2, c2, rng.uniform([0.1, 0.1, 0.02], [0.25, 0.25, 0.1]))
    axis = np.full(3, np.nan)
    point = np.full(3, np.nan)
    q = np.full(num_frames, np.nan)
    J = np.tile(np.eye(4), (num_frames, 1, 1))
    if kind == "revolute":
        axis = random_unit(rng)
        point = c2 + rng.uniform(-0.1, 0.1, 3)
        q = np.deg2rad(rng.uniform(30, 90)) * rng.choice([-1, 1]) * s
        for t in range(num_frames):
            R = rotation(axis, q[t])
            J[t] = transform(R, point - R @ point)
    elif kind == "prismatic":
        axis = random_unit(rng)
        q = rng.uniform(0.08, 0.2) * rng.choice([-1, 1]) * s
        for t in range(num_frames):
            J[t] = transform(None, q[t] * axis)
    elif kind == "free":
        a0, a1 = random_unit(rng), random_unit(rng)
        ang = np.deg2rad(rng.uniform(25, 60))
        d = random_unit(rng) * rng.uniform(0.08, 0.15)
        bend = random_unit(rng) * rng.uniform(0.04, 0.08)
        for t in range(num_frames):
            R = rotation(a0, ang * s[t]) @ rotation(a1, 0.7 * ang * s[t] ** 2)
            J[t] = transform(R, c2 - R @ c2 + d * s[t] + bend * np.sin(np.pi * s[t]))
    elif kind != "rigid":
        raise ValueError(kind)
    if static_base is None:
        static_base = bool(rng.random() < 0.5)
    X1 = np.tile(np.eye(4), (num_frames, 1, 1))
    if not static_base:
        ga = random_unit(rng)
        gang = np.deg2rad(rng.uniform(*base_angle_deg))
        gd = random_unit(rng) * rng.uniform(0.03, 0.1)
        for t in range(num_frames):
            R = rotation(ga, gang * s[t])
            X1[t] = transform(R, c1 - R @ c1 + gd * s[t])
    traj1 = np.einsum("tij,mj->mti", X1[:, :3, :3], p1) + X1[:, :3, 3][None]
    X2 = X1 @ J
    traj2 = np.einsum("tij,mj->mti", X2[:, :3, :3], p2) + X2[:, :3, 3][None]
    traj1 = traj1 + rng.normal(0, noise, traj1.shape)
    traj2 = traj2 + rng.normal(0, noise, traj2.shape)
    for traj in (traj1, traj2):
        n_out = int(round(outliers * traj.shape[0]))
        rows = rng.choice(traj.shape[0], n_out, replace=False)
        for r in rows:  # wanders off on its own: a mistracked feature
            walk = np.cumsum(rng.normal(0, 0.004, (num_frames, 3)), axis=0)
            traj[r] = traj[r, 0] + walk
    return Pair(traj1, traj2, kind, axis, point, q, X1, J)


def axis_angle_error_deg(a, b) -> float:
    """Angle between two lines (sign-free), degrees."""
    c = abs(float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.rad2deg(np.arccos(min(1.0, c))))


def line_distance(point, axis, true_point, true_axis) -> float:
    """Distance from ``point`` (on the estimated axis) to the true axis line, metres."""
    a = true_axis / np.linalg.norm(true_axis)
    d = point - true_point
    return float(np.linalg.norm(d - (d @ a) * a))


# --------------------------------------------------------------------------------------
# Unit tests.
# --------------------------------------------------------------------------------------

CFG = JointFittingConfig()


def test_merge_confidences_follows_the_thesis_and_sums_to_one():
    conf = merge_confidences(0.2, 0.5, 0.9)
    np.testing.assert_allclose(conf, [0.2, 0.4, 0.8 * 0.5 * 0.9, 0.8 * 0.5 * 0.1])
    assert conf.sum() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="v: expected a confidence"):
        merge_confidences(0.2, 0.5, 1.5)


def test_rigid_confidence_formula_and_limits():
    assert rigid_confidence(0.1, 0.2, 0.01) == pytest.approx(0.9)
    assert rigid_confidence(0.1, 0.2, 0.5) == 0.0  # clipped
    assert rigid_confidence(0.0, 0.2, 0.1) == 0.0  # a static body and a moving one
    with pytest.raises(ValueError, match="relative_motion"):
        rigid_confidence(0.1, 0.2, -1.0)


def test_body_poses_and_relative_trajectories_recover_the_known_motion():
    rng = np.random.default_rng(0)
    pair = make_pair("revolute", rng, noise=0.0, static_base=False)
    X = body_poses(pair.traj1)
    np.testing.assert_allclose(X, pair.X1, atol=1e-9)
    rel = relative_trajectories(pair.traj2, X)
    expected = np.einsum("tij,mj->mti", pair.J[:, :3, :3], pair.traj2[:, 0]) + pair.J[:, :3, 3]
    np.testing.assert_allclose(rel, expected, atol=1e-9)
    with pytest.raises(ValueError, match="poses_1: expected shape"):
        relative_trajectories(pair.traj2, X[:-1])


def test_prismatic_and_revolute_confidences_separate_lines_from_arcs():
    rng = np.random.default_rng(1)
    line = make_pair("prismatic", rng, noise=0.0005, static_base=True)
    arc = make_pair("revolute", rng, noise=0.0005, static_base=True)
    p_line, axis = prismatic_confidence(line.traj2)
    p_arc, _ = prismatic_confidence(arc.traj2)
    v_arc, c_axis, _ = revolute_confidence(arc.traj2)
    assert p_line > 0.9 and p_arc < 0.3
    assert axis_angle_error_deg(axis, line.axis) < 2.0
    assert v_arc > 0.7
    assert axis_angle_error_deg(c_axis, arc.axis) < 3.0  # the thesis's circle-centre axis


@pytest.mark.parametrize("seed", range(6))
def test_revolute_at_random_axes_with_noise_and_outliers(seed):
    rng = np.random.default_rng(100 + seed)
    pair = make_pair("revolute", rng, noise=0.001, outliers=0.1)
    fit = fit_joint(pair.traj1, pair.traj2)
    assert fit.ok and fit.type == "revolute", fit.message
    assert fit.confidences[2] == fit.confidences.max()
    assert axis_angle_error_deg(fit.axis, pair.axis) < 2.0
    assert line_distance(fit.point, fit.axis, pair.point, pair.axis) < 0.010
    # q is right-handed about the reported axis.
    sign = np.sign(fit.axis @ pair.axis)
    np.testing.assert_allclose(fit.q, sign * pair.q, atol=np.deg2rad(2.0))
    assert fit.q_range[0] <= 0 <= fit.q_range[1]
    assert fit.q_range[1] - fit.q_range[0] == pytest.approx(np.ptp(pair.q), abs=0.02)


@pytest.mark.parametrize("seed", range(6))
def test_prismatic_with_noise_and_outliers(seed):
    rng = np.random.default_rng(200 + seed)
    pair = make_pair("prismatic", rng, noise=0.001, outliers=0.1)
    fit = fit_joint(pair.traj1, pair.traj2)
    assert fit.ok and fit.type == "prismatic", fit.message
    assert axis_angle_error_deg(fit.axis, pair.axis) < 2.0
    sign = np.sign(fit.axis @ pair.axis)
    np.testing.assert_allclose(fit.q, sign * pair.q, atol=0.003)
    assert np.all(np.isnan(fit.point))


@pytest.mark.parametrize("seed", range(4))
def test_rigid_pieces_moving_together_are_rigid(seed):
    rng = np.random.default_rng(300 + seed)
    pair = make_pair("rigid", rng, noise=0.001, outliers=0.1, static_base=False)
    fit = fit_joint(pair.traj1, pair.traj2)
    assert fit.ok and fit.type == "rigid", fit.message
    assert fit.confidences[0] > 0.9


@pytest.mark.parametrize("seed", range(4))
def test_free_motion_is_disconnected(seed):
    rng = np.random.default_rng(400 + seed)
    pair = make_pair("free", rng, noise=0.001, outliers=0.1)
    fit = fit_joint(pair.traj1, pair.traj2)
    assert fit.ok and fit.type == "disconnected", fit.message
    assert np.all(np.isnan(fit.axis))


def test_static_body_against_a_moving_one_is_not_rigid():
    rng = np.random.default_rng(5)
    pair = make_pair("prismatic", rng, static_base=True)
    fit = fit_joint(pair.traj1, pair.traj2)
    assert fit.raw[0] == 0.0
    assert fit.motion[0] < 0.001 < fit.motion[2]


def test_no_motion_at_all_is_not_enough_evidence():
    rng = np.random.default_rng(6)
    pair = make_pair("rigid", rng, static_base=True)
    fit = fit_joint(pair.traj1, pair.traj2)
    assert not fit.ok and fit.type is None
    assert "no motion" in fit.message
    np.testing.assert_array_equal(fit.confidences, 0.0)
    with pytest.raises(ValueError, match="not enough evidence"):
        fit.to_discovered_joint(0, 1)


def test_too_few_points_and_collinear_points_are_refused_with_a_reason():
    rng = np.random.default_rng(7)
    pair = make_pair("revolute", rng)
    fit = fit_joint(pair.traj1[:5], pair.traj2)
    assert not fit.ok and "at least 6" in fit.message
    # B2 collinear: 20 points on a segment.
    line = np.linspace(0, 0.2, 20)[:, None] * np.array([1.0, 0.0, 0.0]) + [0.1, 0.1, 0.8]
    traj_line = np.repeat(line[:, None, :], pair.traj1.shape[1], axis=1)
    traj_line = traj_line + np.linspace(0, 0.1, pair.traj1.shape[1])[None, :, None]
    fit = fit_joint(pair.traj1, traj_line)
    assert not fit.ok and "collinear" in fit.message


def test_coplanar_bodies_register_without_reflection():
    rng = np.random.default_rng(8)
    pair = make_pair("revolute", rng, noise=0.0005, static_base=False)
    # Flatten both bodies onto planes through their centroids (in the first frame),
    # then re-apply the same motion: registration must not return reflections.
    num_t = pair.traj1.shape[1]
    p1 = pair.traj1[:, 0].copy()
    p1[:, 2] = p1[:, 2].mean()
    p2 = pair.traj2[:, 0].copy()
    p2[:, 1] = p2[:, 1].mean()
    X2 = pair.X1 @ pair.J
    t1 = np.einsum("tij,mj->mti", pair.X1[:, :3, :3], p1) + pair.X1[:, :3, 3]
    t2 = np.einsum("tij,mj->mti", X2[:, :3, :3], p2) + X2[:, :3, 3]
    X = body_poses(t1)
    assert np.all(np.linalg.det(X[:, :3, :3]) > 0)
    np.testing.assert_allclose(X, pair.X1, atol=1e-9)
    fit = fit_joint(t1 + rng.normal(0, 5e-4, t1.shape), t2 + rng.normal(0, 5e-4, t2.shape))
    assert num_t == fit.q.shape[0]
    assert fit.type == "revolute", fit.message
    assert axis_angle_error_deg(fit.axis, pair.axis) < 2.0


def test_tiny_arc_never_wins_as_revolute():
    """A 2-degree rotation plus noise: too little arc to call a revolute joint."""
    rng = np.random.default_rng(9)
    for _ in range(5):
        pair = make_pair("revolute", rng, noise=0.002, static_base=True)
        scale = np.deg2rad(2.0) / np.abs(pair.q).max()
        traj2 = pair.traj2.copy()
        # Rebuild B2 with the small rotation.
        p2 = pair.traj2[:, 0]
        for t in range(traj2.shape[1]):
            R = rotation(pair.axis, pair.q[t] * scale)
            traj2[:, t] = (p2 - pair.point) @ R.T + pair.point
        traj2 += rng.normal(0, 0.002, traj2.shape)
        fit = fit_joint(pair.traj1, traj2)
        assert fit.type != "revolute"
        assert fit.raw[2] == 0.0


def test_a_door_swung_four_to_six_degrees_is_revolute_not_disconnected():
    """Between the prismatic gate (3 deg) and the old revolute gate (5 deg) a swing was
    neither, and came out "disconnected" with confidence 1."""
    rng = np.random.default_rng(11)
    frame = np.column_stack(
        [rng.uniform(-0.2, 0.0, 150), rng.uniform(0.0, 0.2, 150), rng.uniform(0, 0.3, 150)]
    )
    door = np.column_stack(
        [rng.uniform(0.02, 0.15, 150), rng.uniform(-0.01, 0.01, 150), rng.uniform(0, 0.3, 150)]
    )
    for degrees in (4.0, 5.0, 6.0):
        qs = np.linspace(0.0, np.deg2rad(degrees), 80)
        traj2 = np.stack([door @ rotation([0, 0, 1], q).T for q in qs], axis=1)
        traj1 = np.repeat(frame[:, None, :], len(qs), axis=1)
        traj1 = traj1 + rng.normal(0, 0.001, traj1.shape)
        traj2 = traj2 + rng.normal(0, 0.001, traj2.shape)
        fit = fit_joint(traj1, traj2)
        assert fit.type == "revolute", (degrees, fit.message, fit.confidences)
        assert axis_angle_error_deg(fit.axis, [0, 0, 1]) < 5.0


def test_noisy_straight_motion_is_never_revolute():
    rng = np.random.default_rng(10)
    for _ in range(5):
        pair = make_pair("prismatic", rng, noise=0.003, outliers=0.1)
        fit = fit_joint(pair.traj1, pair.traj2)
        # 3 mm noise on an 8-20 cm push: the 5 % cylinder may reject it (disconnected),
        # but the noise-level relative rotation must never be taken for a revolute joint.
        assert fit.type != "revolute", fit.message
        assert fit.raw[2] == 0.0


def test_missing_samples_nan_are_tolerated():
    rng = np.random.default_rng(11)
    pair = make_pair("revolute", rng, noise=0.001)
    t1, t2 = pair.traj1.copy(), pair.traj2.copy()
    for traj in (t1, t2):
        mask = rng.random(traj.shape[:2]) < 0.2
        mask[:, 0] = False
        traj[mask] = np.nan
    fit = fit_joint(t1, t2)
    assert fit.type == "revolute", fit.message
    assert axis_angle_error_deg(fit.axis, pair.axis) < 2.0


@pytest.mark.parametrize(
    "kind, k_true, tolerance", [("revolute", 0.8, 0.015), ("prismatic", 1.25, 0.08)]
)
def test_scale_search_recovers_a_known_relative_scale(kind, k_true, tolerance):
    """A prismatic joint's scale shows only through the curvature that a wrong k adds to
    the straight relative trajectories (from B1's rotation), so it is found less sharply."""
    rng = np.random.default_rng(12)
    # The scale shows through the object's global motion (a prismatic joint's relative
    # trajectories stay straight at any scale unless B1 also rotates): a 25-35 deg turn.
    pair = make_pair(
        kind, rng, noise=0.0005, static_base=False, num_frames=40, base_angle_deg=(25, 35)
    )
    # B2 reconstructed at lambda2 = lambda1 / k.
    fit = fit_joint(pair.traj1, pair.traj2 / k_true, scale_known=False)
    assert fit.type == kind, fit.message
    assert fit.relative_scale == pytest.approx(k_true, abs=tolerance)
    # A scale error of dk adds dk times B1's translation to the relative motion, which
    # tilts a prismatic axis (about 6 deg at dk = 0.05 here).
    assert axis_angle_error_deg(fit.axis, pair.axis) < (2.0 if kind == "revolute" else 10.0)


def test_fit_from_body_motions_and_to_discovered_joint():
    rng = np.random.default_rng(13)
    pair = make_pair("revolute", rng, noise=0.0)
    m1 = BodyMotion(
        body=0,
        feature_rows=np.arange(40),
        points=pair.traj1[:, 0],
        poses=pair.X1,
        scale_known=True,
    )
    m2 = BodyMotion(
        body=1,
        feature_rows=np.arange(40, 80),
        points=pair.traj2[:, 0],
        poses=pair.X1 @ pair.J,
        scale_known=True,
    )
    fit = fit_joint_from_motions(m1, m2)
    assert fit.type == "revolute"
    joint = fit.to_discovered_joint(0, 1)
    assert joint.type == "revolute" and joint.child == 1
    assert axis_angle_error_deg(joint.axis, pair.axis) < 0.1
    bad = BodyMotion(
        body=2,
        feature_rows=np.arange(3),
        points=np.zeros((3, 3)),
        poses=pair.X1,
        scale_known=True,
        ok=False,
        message="too few features",
    )
    fit = fit_joint_from_motions(m1, bad)
    assert not fit.ok and "too few features" in fit.message
    with pytest.raises(ValueError, match="motion_2: expected a BodyMotion"):
        fit_joint_from_motions(m1, pair.traj2)


def test_malformed_input_raises_value_error_naming_the_argument():
    with pytest.raises(ValueError, match="trajectories_1: expected shape"):
        fit_joint(np.zeros((10, 5)), np.zeros((10, 5, 3)))
    with pytest.raises(ValueError, match="trajectories_2: expected 5 frames"):
        fit_joint(np.zeros((10, 5, 3)), np.zeros((10, 6, 3)))
    with pytest.raises(ValueError, match="infinite"):
        fit_joint(np.full((10, 5, 3), np.inf), np.zeros((10, 5, 3)))
    with pytest.raises(ValueError, match="cylinder_radius_fraction"):
        JointFittingConfig(cylinder_radius_fraction=2.0)


# --------------------------------------------------------------------------------------
# Accuracy over random trials (slow; also printed by running this file as a script).
# --------------------------------------------------------------------------------------

KINDS = ("revolute", "prismatic", "rigid", "free")
EXPECTED = {
    "revolute": "revolute",
    "prismatic": "prismatic",
    "rigid": "rigid",
    "free": "disconnected",
}


def accuracy_table(
    trials: int,
    *,
    noise: float,
    outliers: float,
    seed: int = 2024,
    config: JointFittingConfig | None = None,
):
    """Per joint type: type accuracy, axis errors (deg), axis position errors (mm), time."""
    rng = np.random.default_rng(seed)
    rows = {}
    for kind in KINDS:
        right, ang, pos, times = 0, [], [], []
        for _ in range(trials):
            pair = make_pair(
                kind,
                rng,
                noise=noise,
                outliers=outliers,
                static_base=False if kind == "rigid" else None,
            )
            t0 = time.perf_counter()
            fit = fit_joint(pair.traj1, pair.traj2, config=config)
            times.append(time.perf_counter() - t0)
            if fit.type == EXPECTED[kind]:
                right += 1
                if kind in ("revolute", "prismatic"):
                    ang.append(axis_angle_error_deg(fit.axis, pair.axis))
                if kind == "revolute":
                    pos.append(1000 * line_distance(fit.point, fit.axis, pair.point, pair.axis))
        rows[kind] = (right / trials, ang, pos, float(np.mean(times)))
    return rows


def format_table(rows, title: str) -> str:
    lines = [
        title,
        "| joint | type acc. | axis err. median / max (deg) "
        "| axis pos. err. median / max (mm) | ms/fit |",
        "|---|---|---|---|---|",
    ]
    for kind, (acc, ang, pos, t) in rows.items():
        a = f"{np.median(ang):.2f} / {np.max(ang):.2f}" if ang else "-"
        p = f"{np.median(pos):.1f} / {np.max(pos):.1f}" if pos else "-"
        lines.append(f"| {kind} | {acc:.2f} | {a} | {p} | {1000 * t:.0f} |")
    return "\n".join(lines)


@pytest.mark.slow
def test_accuracy_over_random_trials():
    rows = accuracy_table(50, noise=0.001, outliers=0.1)
    print(format_table(rows, "noise 1 mm, 10 % outliers, 50 trials per type"))
    for kind, (acc, ang, pos, _) in rows.items():
        assert acc >= 0.9, (kind, acc)
        if ang:
            assert np.median(ang) < 1.0
        if pos:
            assert np.median(pos) < 5.0


def monocular_table(trials: int, *, noise: float, seed: int = 7) -> str:
    """Type accuracy and relative-scale error with B2 at a random scale k in [0.7, 1.3]."""
    rng = np.random.default_rng(seed)
    lines = [
        f"monocular (scale search), noise {noise * 1000:.0f} mm, 5 % outliers, {trials} trials,"
        " B1 turning 25-35 deg",
        "| joint | type acc. | abs(k error) median / max | axis err. median (deg) | s/fit |",
        "|---|---|---|---|---|",
    ]
    for kind in KINDS:
        right, k_err, ang, times = 0, [], [], []
        for _ in range(trials):
            pair = make_pair(
                kind, rng, noise=noise, outliers=0.05, static_base=False, base_angle_deg=(25, 35)
            )
            k_true = rng.uniform(0.7, 1.3)
            t0 = time.perf_counter()
            fit = fit_joint(pair.traj1, pair.traj2 / k_true, scale_known=False)
            times.append(time.perf_counter() - t0)
            if fit.type == EXPECTED[kind]:
                right += 1
                if kind != "free":
                    k_err.append(abs(fit.relative_scale - k_true))
                if kind in ("revolute", "prismatic"):
                    ang.append(axis_angle_error_deg(fit.axis, pair.axis))
        k = f"{np.median(k_err):.3f} / {np.max(k_err):.3f}" if k_err else "-"
        a = f"{np.median(ang):.2f}" if ang else "-"
        lines.append(f"| {kind} | {right / trials:.2f} | {k} | {a} | {np.mean(times):.1f} |")
    return "\n".join(lines)


#: The thesis's values taken literally where this module widens them (fixed 5 % cylinder
#: and c = 0.03 whatever the noise, the longest trajectory as is, every point counted).
THESIS_LITERAL = JointFittingConfig(noise_sigmas=0.0, longest_quantile=1.0, weight_by_length=False)

if __name__ == "__main__":
    for noise, outliers in ((0.001, 0.05), (0.001, 0.1), (0.003, 0.1)):
        rows = accuracy_table(50, noise=noise, outliers=outliers)
        print(
            format_table(
                rows, f"noise {noise * 1000:.0f} mm, {outliers:.0%} outliers, 50 trials per type"
            )
        )
        print()
    for noise in (0.001, 0.003):
        rows = accuracy_table(50, noise=noise, outliers=0.1, config=THESIS_LITERAL)
        title = f"thesis-literal config, noise {noise * 1000:.0f} mm, 10% outliers, 50 trials"
        print(format_table(rows, title))
        print()
    print(monocular_table(10, noise=0.001))


def test_small_hinge_motion_on_a_far_pushed_object_is_not_rigid():
    """Eq. 9.15 alone rates this about 80 % rigid (the object moved 5x more than the hinge);
    the relative motion is far above the noise, so it must stay a revolute joint."""
    rng = np.random.default_rng(14)
    num_t = 60
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, num_t))
    p1 = box_cloud(rng, 40, np.array([0.0, 0.0, 0.8]), np.array([0.25, 0.2, 0.1]))
    p2 = box_cloud(rng, 40, np.array([0.0, 0.1, 0.8]), np.array([0.08, 0.06, 0.02]))
    axis, point = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.07, 0.8])
    traj1, traj2 = [], []
    for t in range(num_t):
        R1 = rotation([0.0, 0.0, 1.0], 0.5 * s[t])
        X1 = transform(R1, np.array([0.0, 0.0, 0.8]) - R1 @ [0.0, 0.0, 0.8] + [0.25 * s[t], 0, 0])
        Rj = rotation(axis, 0.3 * s[t])
        X2 = X1 @ transform(Rj, point - Rj @ point)
        traj1.append(p1 @ X1[:3, :3].T + X1[:3, 3])
        traj2.append(p2 @ X2[:3, :3].T + X2[:3, 3])
    traj1 = np.swapaxes(np.array(traj1), 0, 1) + rng.normal(0, 0.001, (40, num_t, 3))
    traj2 = np.swapaxes(np.array(traj2), 0, 1) + rng.normal(0, 0.001, (40, num_t, 3))
    fit = fit_joint(traj1, traj2)
    ratio = 1 - fit.motion[2] / min(fit.motion[0], fit.motion[1])
    assert ratio > 0.6  # what eq. 9.15 alone would say
    assert fit.type == "revolute", fit.message
    assert fit.raw[0] == 0.0
    assert axis_angle_error_deg(fit.axis, axis) < 2.0
