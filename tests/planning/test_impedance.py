"""Tests of the impedance and joint-PD control laws with hand-made Jacobians."""

import numpy as np
import pytest

from planning.impedance import (
    cap_norm,
    cartesian_impedance_force,
    clip_torque,
    impedance_torque,
    joint_pd_torque,
    null_space_projector,
    posture_along,
)


def test_cap_norm_keeps_direction():
    np.testing.assert_allclose(cap_norm([3.0, 4.0, 0.0], 10.0), [3, 4, 0])
    np.testing.assert_allclose(cap_norm([30.0, 40.0, 0.0], 10.0), [6, 8, 0])
    np.testing.assert_allclose(cap_norm([0.0, 0.0, 0.0], 1.0), [0, 0, 0])
    with pytest.raises(ValueError, match="max_norm"):
        cap_norm([1.0], -1.0)


def test_impedance_force_spring_damper_and_cap():
    f = cartesian_impedance_force(
        [0, 0, 0], [0.1, 0, 0], [0.01, 0, 0], stiffness=500, damping=20, max_force=50
    )
    np.testing.assert_allclose(f, [500 * 0.01 - 20 * 0.1, 0, 0])
    f = cartesian_impedance_force(
        [0, 0, 0], [0, 0, 0], [1.0, 1.0, 0], stiffness=500, damping=20, max_force=15
    )
    assert np.linalg.norm(f) == pytest.approx(15.0)
    np.testing.assert_allclose(f / 15.0, [2**-0.5, 2**-0.5, 0])
    with pytest.raises(ValueError, match="p_W"):
        cartesian_impedance_force(
            [np.nan, 0, 0], [0, 0, 0], [0, 0, 0], stiffness=1, damping=1, max_force=1
        )
    with pytest.raises(ValueError, match="stiffness"):
        cartesian_impedance_force(
            [0, 0, 0], [0, 0, 0], [0, 0, 0], stiffness=-1, damping=1, max_force=1
        )


def test_torque_is_jacobian_transpose_force_plus_gravity():
    # A planar 2-link arm (lengths 1, 1) at q = (0, pi/2): tip at (1, 1).
    J = np.array([[-1.0, -1.0], [1.0, 0.0], [0.0, 0.0]])
    g = np.array([2.0, 0.5])
    tau = impedance_torque(J, [0.0, 3.0, 0.0], g)
    np.testing.assert_allclose(tau, [3.0 + 2.0, 0.0 + 0.5])


def test_null_space_posture_torque_makes_no_tip_force():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(3, 7))
    A = rng.normal(size=(7, 7))
    M = A @ A.T + 7 * np.eye(7)
    tau0 = rng.normal(size=7)
    for mass in (None, M):
        Nt = null_space_projector(J, mass)
        tau_null = Nt @ tau0
        if mass is None:
            # Static: the torque maps to zero tip force, F = pinv(J^T) tau.
            np.testing.assert_allclose(np.linalg.pinv(J.T) @ tau_null, 0, atol=1e-8)
        else:
            # Dynamic: no tip acceleration, J M^-1 tau = 0.
            np.testing.assert_allclose(J @ np.linalg.solve(M, tau_null), 0, atol=1e-10)
        # A projector: applying it twice changes nothing.
        np.testing.assert_allclose(Nt @ Nt, Nt, atol=1e-8)
    # With the posture term the task part of the torque is unchanged.
    tau = impedance_torque(J, [1.0, 2.0, 3.0], np.zeros(7), posture_torque=tau0, M=M)
    np.testing.assert_allclose(
        J @ np.linalg.solve(M, tau), J @ np.linalg.solve(M, J.T @ [1.0, 2.0, 3.0]), atol=1e-10
    )


def test_joint_pd():
    tau = joint_pd_torque(
        [0, 0], [0, 1], [1, 0], [0, 0], kp=[10, 10], kd=2, gravity_torque=[0.5, 0]
    )
    np.testing.assert_allclose(tau, [10.5, -2.0])
    M = np.array([[2.0, 0.0], [0.0, 3.0]])
    tau = joint_pd_torque([0, 0], [0, 0], [1, 1], [0, 0], kp=4, kd=0, M=M, a_desired=[1, 0])
    np.testing.assert_allclose(tau, [2 * 5, 3 * 4])
    with pytest.raises(ValueError, match="a_desired"):
        joint_pd_torque([0], [0], [0], [0], kp=1, kd=1, a_desired=[1])
    with pytest.raises(ValueError, match="v_desired"):
        joint_pd_torque([0, 0], [0, 0], [0, 0], [0], kp=1, kd=1)


def test_clip_torque_respects_limits_and_removes_nan():
    out = clip_torque([500.0, -500.0, 3.0, np.nan], [320.0, 320.0, 176.0, 110.0])
    np.testing.assert_allclose(out, [320.0, -320.0, 3.0, 0.0])
    with pytest.raises(ValueError, match="effort_limits"):
        clip_torque([1.0, 2.0], [1.0, 0.0])


def test_posture_along_interpolates_and_clips():
    a, b = np.zeros(3), np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(posture_along(a, b, 0.0), a)
    np.testing.assert_allclose(posture_along(a, b, 0.25), 0.25 * b)
    np.testing.assert_allclose(posture_along(a, b, 1.7), b)
    np.testing.assert_allclose(posture_along(a, b, -1.0), a)
    with pytest.raises(ValueError, match="q_to"):
        posture_along(a, np.zeros(2), 0.5)
    with pytest.raises(ValueError, match="fraction"):
        posture_along(a, b, float("nan"))
