"""The push controller's control laws as pure functions (numpy only).

* Joint-space PD with gravity compensation, optionally shaped by the mass matrix
  (computed torque without the Coriolis term), for following the approach trajectory.
* Cartesian impedance at the fingertip for the push: a spring-damper force
  ``F = K (p_d - p) + D (v_d - v)`` whose norm is capped at the command's maximum
  force, mapped to torques ``tau = J^T F + g(q) + N^T tau_posture`` with a
  null-space posture term that keeps the redundant arm near a nominal configuration.
* Joint-torque clipping at the actuators' effort limits.

Sign convention: ``g(q)`` here is the torque that *holds the arm against gravity*
(Drake's ``-CalcGravityGeneralizedForces``). Units: N, N*m, m, rad, s.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "cap_norm",
    "cartesian_impedance_force",
    "clip_torque",
    "impedance_torque",
    "joint_pd_torque",
    "null_space_projector",
    "posture_along",
]


def _vector(name: str, value, size: int | None = None) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.ndim != 1 or (size is not None and v.shape[0] != size):
        want = f"({size},)" if size is not None else "(n,)"
        raise ValueError(f"{name}: expected shape {want}, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: expected finite values, got {v}")
    return v


def _gain(name: str, value, size: int) -> np.ndarray:
    g = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
    if not np.all(np.isfinite(g)) or np.any(g < 0):
        raise ValueError(f"{name}: expected finite non-negative gains, got {value}")
    return g


def cap_norm(vector, max_norm: float) -> np.ndarray:
    """Scales ``vector`` down so that its Euclidean norm is at most ``max_norm``.

    Args:
        vector: any finite 1-D vector.
        max_norm: the cap (>= 0).

    Returns:
        The vector itself if its norm is within the cap, else the same direction
        with norm ``max_norm``.

    Raises:
        ValueError: a non-finite vector or a negative/non-finite cap.
    """
    v = _vector("vector", vector)
    max_norm = float(max_norm)
    if not np.isfinite(max_norm) or max_norm < 0:
        raise ValueError(f"max_norm: expected a finite value >= 0, got {max_norm}")
    norm = float(np.linalg.norm(v))
    if norm <= max_norm or norm == 0.0:
        return v
    return v * (max_norm / norm)


def cartesian_impedance_force(
    p_W,
    v_W,
    p_desired_W,
    *,
    stiffness,
    damping,
    max_force: float,
    v_desired_W=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """The fingertip force of a Cartesian spring-damper, capped in norm.

    Args:
        p_W: (3,) fingertip position, m.
        v_W: (3,) fingertip velocity, m/s.
        p_desired_W: (3,) where the spring pulls the fingertip, m.
        stiffness: scalar or (3,) translational stiffness, N/m.
        damping: scalar or (3,) translational damping, N*s/m.
        max_force: cap on the force's norm, N.
        v_desired_W: (3,) desired fingertip velocity, m/s.

    Returns:
        (3,) force on the fingertip, N, with norm <= ``max_force``.

    Raises:
        ValueError: wrong shapes, non-finite values, negative gains or cap.
    """
    p = _vector("p_W", p_W, 3)
    v = _vector("v_W", v_W, 3)
    p_d = _vector("p_desired_W", p_desired_W, 3)
    v_d = _vector("v_desired_W", v_desired_W, 3)
    k = _gain("stiffness", stiffness, 3)
    d = _gain("damping", damping, 3)
    return cap_norm(k * (p_d - p) + d * (v_d - v), max_force)


def null_space_projector(J, M=None) -> np.ndarray:
    """The torque null-space projector ``N^T = I - J^T Jbar^T`` of a task Jacobian.

    Torques ``N^T tau0`` produce no task-space force (static case, or with
    ``M`` no task acceleration: the dynamically consistent version).

    Args:
        J: (m, n) task Jacobian (m <= n).
        M: optional (n, n) mass matrix; with it ``Jbar = M^-1 J^T (J M^-1 J^T)^-1``,
            without it ``Jbar = pinv(J)`` (for a full-row-rank ``J``).

    Returns:
        (n, n) projector ``N^T`` to apply to a posture torque.

    Raises:
        ValueError: wrong shapes or non-finite values.
    """
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or not np.all(np.isfinite(J)):
        raise ValueError(f"J: expected a finite 2-D Jacobian, got shape {J.shape}")
    n = J.shape[1]
    if M is None:
        # pinv(J) for a full-row-rank J, J^T (J J^T)^-1, with a tiny damping against
        # singular configurations (cheaper than an SVD in a 500 Hz control loop).
        Jbar = J.T @ np.linalg.solve(J @ J.T + 1e-9 * np.eye(J.shape[0]), np.eye(J.shape[0]))
    else:
        M = np.asarray(M, dtype=float)
        if M.shape != (n, n) or not np.all(np.isfinite(M)):
            raise ValueError(f"M: expected a finite ({n}, {n}) mass matrix, got shape {M.shape}")
        Minv_Jt = np.linalg.solve(M, J.T)
        Lambda_inv = J @ Minv_Jt
        Jbar = Minv_Jt @ np.linalg.pinv(Lambda_inv)
    return np.eye(n) - J.T @ Jbar.T


def posture_along(q_from, q_to, fraction: float) -> np.ndarray:
    """The null-space posture target a fraction of the way from ``q_from`` to ``q_to``.

    During the force-limited descent the fingertip's set point moves from the hover to
    the pre-push point; a posture target that moves with it (rather than sitting at the
    pre-push configuration from the start) leaves the posture term nothing to pull
    against at the switch from the joint trajectory, where the arm is at ``q_from``.

    Args:
        q_from, q_to: (n,) joint positions at the start and the end of the motion, rad.
        fraction: how far along, clipped to [0, 1].

    Returns:
        (n,) ``q_from + fraction * (q_to - q_from)``, rad.

    Raises:
        ValueError: wrong shapes, non-finite values or a non-finite fraction.
    """
    a = _vector("q_from", q_from)
    b = _vector("q_to", q_to, a.shape[0])
    fraction = float(fraction)
    if not np.isfinite(fraction):
        raise ValueError(f"fraction: expected a finite value, got {fraction}")
    return a + float(np.clip(fraction, 0.0, 1.0)) * (b - a)


def impedance_torque(J, force_W, gravity_torque, *, posture_torque=None, M=None) -> np.ndarray:
    """Joint torques ``tau = J^T F + g(q) + N^T tau_posture``.

    Args:
        J: (3, n) translational Jacobian of the fingertip, m/rad.
        force_W: (3,) fingertip force (already capped), N.
        gravity_torque: (n,) torque that holds the arm against gravity, N*m.
        posture_torque: optional (n,) posture torque, projected into the null space, N*m.
        M: optional (n, n) mass matrix for the dynamically consistent projector.

    Returns:
        (n,) joint torques, N*m (not yet clipped; see :func:`clip_torque`).

    Raises:
        ValueError: wrong shapes or non-finite values.
    """
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] != 3 or not np.all(np.isfinite(J)):
        raise ValueError(f"J: expected a finite (3, n) Jacobian, got shape {J.shape}")
    n = J.shape[1]
    F = _vector("force_W", force_W, 3)
    g = _vector("gravity_torque", gravity_torque, n)
    tau = J.T @ F + g
    if posture_torque is not None:
        tau0 = _vector("posture_torque", posture_torque, n)
        tau = tau + null_space_projector(J, M) @ tau0
    return tau


def joint_pd_torque(
    q, v, q_desired, v_desired, *, kp, kd, gravity_torque=None, M=None, a_desired=None
) -> np.ndarray:
    """Joint-space PD with optional gravity compensation and mass-matrix shaping.

    ``tau = S (kp (q_d - q) + kd (v_d - v) + a_d) + g``, where ``S = M`` when a mass
    matrix is given (the gains are then accelerations: 1/s^2 and 1/s) and ``S = I``
    otherwise (the gains are N*m/rad and N*m*s/rad).

    Args:
        q, v: (n,) measured positions (rad) and velocities (rad/s).
        q_desired, v_desired: (n,) the reference.
        kp, kd: scalar or (n,) gains (>= 0).
        gravity_torque: optional (n,) torque holding the arm against gravity, N*m.
        M: optional (n, n) mass matrix.
        a_desired: optional (n,) feed-forward acceleration, rad/s^2 (needs ``M``).

    Returns:
        (n,) joint torques, N*m.

    Raises:
        ValueError: wrong shapes, non-finite values, negative gains, ``a_desired`` without ``M``.
    """
    q = _vector("q", q)
    n = q.shape[0]
    v = _vector("v", v, n)
    e = _vector("q_desired", q_desired, n) - q
    de = _vector("v_desired", v_desired, n) - v
    acc = _gain("kp", kp, n) * e + _gain("kd", kd, n) * de
    if a_desired is not None:
        if M is None:
            raise ValueError("a_desired: a feed-forward acceleration needs the mass matrix M")
        acc = acc + _vector("a_desired", a_desired, n)
    if M is not None:
        M = np.asarray(M, dtype=float)
        if M.shape != (n, n) or not np.all(np.isfinite(M)):
            raise ValueError(f"M: expected a finite ({n}, {n}) mass matrix, got shape {M.shape}")
        tau = M @ acc
    else:
        tau = acc
    if gravity_torque is not None:
        tau = tau + _vector("gravity_torque", gravity_torque, n)
    return tau


def clip_torque(tau, effort_limits) -> np.ndarray:
    """Clips each joint torque to ``[-limit, limit]``.

    Args:
        tau: (n,) joint torques, N*m. Non-finite entries become 0 (never send NaN).
        effort_limits: (n,) positive limits, N*m.

    Returns:
        (n,) clipped torques.

    Raises:
        ValueError: wrong shapes or non-positive limits.
    """
    tau = np.asarray(tau, dtype=float)
    if tau.ndim != 1:
        raise ValueError(f"tau: expected a 1-D vector, got shape {tau.shape}")
    limits = np.asarray(effort_limits, dtype=float)
    if limits.shape != tau.shape or not np.all(limits > 0):
        raise ValueError(
            f"effort_limits: expected {tau.shape[0]} positive limits, got {effort_limits}"
        )
    tau = np.where(np.isfinite(tau), tau, 0.0)
    return np.clip(tau, -limits, limits)
