"""Arm motion for the pushes: fingertip inverse kinematics and ruckig joint trajectories.

* :func:`solve_fingertip_ik` places the ``pusher_tip`` frame at a point with pydrake's
  ``InverseKinematics``: the fingertip pointing down within a cone, joint limits, the
  flange and a few points along the arm kept above the table by a margin, and a
  posture cost toward a nominal configuration. It solves with SNOPT when the drake
  wheel has it (it does for 1.51.1), else IPOPT, else NLopt, and returns success
  and a reason instead of raising when there is no solution.
* :func:`clear_pre_push_offset` moves the pre-push point back along the push until the
  fingertip's vertical descent onto it passes no point of the object (a perceived point
  cloud): the descent does not land on a door frame's lintel or a tricycle's frame.
* :func:`plan_joint_trajectory` chains time-optimal, jerk-limited ruckig segments
  through joint waypoints (stopping at each), from the current position and
  velocity, with the arm's velocity limits (and chosen acceleration and jerk
  limits) scaled down for safety, sampled at a fixed period.

Units: m, rad, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.solvers import IpoptSolver, NloptSolver, SnoptSolver
from pydrake.systems.framework import Context
from ruckig import InputParameter, Result, Ruckig, Trajectory

__all__ = [
    "ArmLimits",
    "FingertipIkConfig",
    "IkResult",
    "JointTrajectory",
    "TrajectoryConfig",
    "arm_joint_indices",
    "arm_limits",
    "clear_pre_push_offset",
    "piecewise_duration",
    "piecewise_setpoint",
    "plan_joint_trajectory",
    "solve_fingertip_ik",
]


@dataclass(frozen=True)
class ArmLimits:
    """The arm's joint limits (all (n,) arrays, in the arm's joint order).

    Fields:
        lower, upper: position limits, rad.
        velocity: velocity limits, rad/s.
        effort: torque limits, N*m.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def _arm_joints(plant: MultibodyPlant, arm: ModelInstanceIndex) -> list:
    joints = [plant.get_joint(j) for j in plant.GetJointIndices(arm)]
    joints = [j for j in joints if j.num_velocities() == 1]
    if not joints:
        raise ValueError(f"arm: model instance {arm} has no one-dof joints")
    return joints


def arm_joint_indices(
    plant: MultibodyPlant, arm: ModelInstanceIndex
) -> tuple[np.ndarray, np.ndarray]:
    """The arm's indices into the plant's full position and velocity vectors.

    Returns:
        (position indices, velocity indices), each (n,) int arrays in joint order.
    """
    joints = _arm_joints(plant, arm)
    return (
        np.array([j.position_start() for j in joints], dtype=int),
        np.array([j.velocity_start() for j in joints], dtype=int),
    )


def arm_limits(plant: MultibodyPlant, arm: ModelInstanceIndex) -> ArmLimits:
    """Reads the arm's position, velocity and effort limits from the plant.

    Raises:
        ValueError: if a joint has no finite velocity limit or an actuator lacks an effort limit.
    """
    joints = _arm_joints(plant, arm)
    effort = np.full(len(joints), np.inf)
    by_joint = {j.index(): k for k, j in enumerate(joints)}
    for a in plant.GetJointActuatorIndices(arm):
        actuator = plant.get_joint_actuator(a)
        k = by_joint.get(actuator.joint().index())
        if k is not None:
            effort[k] = actuator.effort_limit()
    velocity = np.array([j.velocity_upper_limits()[0] for j in joints])
    if not np.all(np.isfinite(velocity)) or not np.all(np.isfinite(effort)):
        raise ValueError(
            f"arm: expected finite velocity and effort limits, got {velocity} and {effort}"
        )
    return ArmLimits(
        lower=np.array([j.position_lower_limits()[0] for j in joints]),
        upper=np.array([j.position_upper_limits()[0] for j in joints]),
        velocity=velocity,
        effort=effort,
    )


@dataclass(frozen=True, kw_only=True)
class FingertipIkConfig:
    """Parameters of the fingertip inverse kinematics.

    Fields:
        tip_frame: the fingertip frame of the arm model.
        tip_axis_frame: the frame whose +z axis points from the flange to the fingertip.
        max_tilt: largest angle between that axis and straight down (world -z), rad.
        position_tolerance: half width of the box around the target the tip must reach, m.
        table_height: z of the table top, m.
        clearance_frames: frames kept above the table by ``clearance`` (their origins).
        clearance: margin above the table for those frames, m.
        posture_weight: weight of the quadratic posture cost, 1/rad^2.
        solver: "auto" (SNOPT, else IPOPT, else NLopt), "snopt", "ipopt" or "nlopt".
    """

    tip_frame: str = "pusher_tip"
    tip_axis_frame: str = "iiwa_link_7"
    max_tilt: float = 0.6
    position_tolerance: float = 1e-3
    table_height: float = 0.0
    clearance_frames: tuple[str, ...] = ("iiwa_flange", "iiwa_link_6", "iiwa_link_5", "iiwa_link_4")
    clearance: float = 0.06
    posture_weight: float = 1.0
    solver: str = "auto"

    def __post_init__(self):
        if not 0 < float(self.max_tilt) <= np.pi:
            raise ValueError(f"max_tilt: expected an angle in (0, pi] rad, got {self.max_tilt}")
        if not float(self.position_tolerance) > 0:
            raise ValueError(
                f"position_tolerance: expected a positive tolerance in m, got "
                f"{self.position_tolerance}"
            )
        if self.solver not in ("auto", "snopt", "ipopt", "nlopt"):
            raise ValueError(
                f"solver: expected 'auto', 'snopt', 'ipopt' or 'nlopt', got {self.solver!r}"
            )


@dataclass(frozen=True)
class IkResult:
    """The answer of :func:`solve_fingertip_ik`.

    Fields:
        success: True when every constraint holds at the returned configuration.
        q: (n,) arm joint positions (the solver's last iterate on failure), rad.
        reason: empty on success, else what went wrong.
        tip_error: distance from the fingertip to the target at ``q``, m.
    """

    success: bool
    q: np.ndarray
    reason: str = ""
    tip_error: float = float("nan")


def _solver(name: str):
    candidates = {"snopt": SnoptSolver, "ipopt": IpoptSolver, "nlopt": NloptSolver}
    order = ["snopt", "ipopt", "nlopt"] if name == "auto" else [name]
    for key in order:
        solver = candidates[key]()
        if solver.available() and solver.enabled():
            return solver
    raise ValueError(f"solver: {name!r} is not available in this drake build")


def solve_fingertip_ik(
    plant: MultibodyPlant,
    context: Context,
    arm: ModelInstanceIndex,
    p_WT,
    *,
    q_seed,
    q_nominal=None,
    config: FingertipIkConfig | None = None,
    lean_W=None,
) -> IkResult:
    """Finds arm joint positions that put the fingertip at ``p_WT``.

    The positions of every other model in ``context`` are held fixed. The context
    is used as scratch space by the solver (its arm positions change): pass one
    that you own.

    Args:
        plant: a finalized plant holding the arm.
        context: a context of ``plant`` (other models' positions are taken from it).
        arm: the arm's model instance.
        p_WT: (3,) target fingertip position in the world, m.
        q_seed: (n,) initial guess for the arm, rad (tried first).
        q_nominal: (n,) posture the cost pulls toward (default: ``q_seed``); also tried as a seed.
        config: the IK parameters.
        lean_W: optional horizontal direction (3,) the tool may lean toward: the axis
            from the flange to the fingertip then stays between straight down and
            ``max_tilt`` toward ``lean_W`` (the flange and the rod stay behind the
            fingertip, e.g. away from the face a push presses on), instead of anywhere
            within ``max_tilt`` of straight down.

    Returns:
        An :class:`IkResult`; on failure ``success`` is False and ``reason`` says why.

    Raises:
        ValueError: a non-finite target or seeds of the wrong size (a programming error,
            not an unreachable target).
    """
    config = config or FingertipIkConfig()
    p_WT = np.asarray(p_WT, dtype=float)
    if p_WT.shape != (3,) or not np.all(np.isfinite(p_WT)):
        raise ValueError(f"p_WT: expected a finite 3-vector, got {p_WT}")
    q_idx, _ = arm_joint_indices(plant, arm)
    n = len(q_idx)
    q_seed = np.asarray(q_seed, dtype=float)
    if q_seed.shape != (n,) or not np.all(np.isfinite(q_seed)):
        raise ValueError(f"q_seed: expected {n} finite joint positions, got {q_seed}")
    q_nominal = q_seed if q_nominal is None else np.asarray(q_nominal, dtype=float)
    if q_nominal.shape != (n,) or not np.all(np.isfinite(q_nominal)):
        raise ValueError(f"q_nominal: expected {n} finite joint positions, got {q_nominal}")
    limits = arm_limits(plant, arm)

    world = plant.world_frame()
    tip = plant.GetFrameByName(config.tip_frame, arm)
    ik = InverseKinematics(plant, context, with_joint_limits=True)
    q = ik.q()
    prog = ik.get_mutable_prog()
    tol = config.position_tolerance
    ik.AddPositionConstraint(tip, np.zeros(3), world, p_WT - tol, p_WT + tol)
    axis_W = np.array([0.0, 0.0, -1.0])
    half_angle = config.max_tilt
    if lean_W is not None:
        lean = np.asarray(lean_W, dtype=float)
        if lean.shape != (3,) or not np.all(np.isfinite(lean)):
            raise ValueError(f"lean_W: expected a finite 3-vector, got {lean_W}")
        lean = lean - lean[2] * np.array([0.0, 0.0, 1.0])
        if np.linalg.norm(lean) > 1e-9:
            # A cone of half the tilt around an axis tilted by half the tilt toward lean.
            half_angle = 0.5 * config.max_tilt
            axis_W = axis_W + np.tan(half_angle) * lean / np.linalg.norm(lean)
            axis_W = axis_W / np.linalg.norm(axis_W)
    ik.AddAngleBetweenVectorsConstraint(
        plant.GetFrameByName(config.tip_axis_frame, arm),
        np.array([0.0, 0.0, 1.0]),
        world,
        axis_W,
        0.0,
        half_angle,
    )
    z_min = config.table_height + config.clearance
    for name in config.clearance_frames:
        ik.AddPositionConstraint(
            plant.GetFrameByName(name, arm),
            np.zeros(3),
            world,
            np.array([-np.inf, -np.inf, z_min]),
            np.array([np.inf, np.inf, np.inf]),
        )
    q_all = plant.GetPositions(context)
    others = np.setdiff1d(np.arange(plant.num_positions()), q_idx)
    if len(others):
        prog.AddBoundingBoxConstraint(q_all[others], q_all[others], q[others])
    q_arm = q[q_idx]
    prog.AddQuadraticErrorCost(config.posture_weight * np.eye(n), q_nominal, q_arm)

    solver = _solver(config.solver)
    best = None
    for seed in (q_seed, q_nominal):
        guess = q_all.copy()
        guess[q_idx] = np.clip(seed, limits.lower, limits.upper)
        result = solver.Solve(prog, guess, None)
        q_sol = np.asarray(result.GetSolution(q))[q_idx]
        plant.SetPositions(context, arm, q_sol)
        p = plant.CalcRelativeTransform(context, world, tip).translation()
        err = float(np.linalg.norm(p - p_WT))
        if result.is_success():
            return IkResult(success=True, q=q_sol, reason="", tip_error=err)
        reason = (
            f"IK failed ({result.get_solver_id().name()}: {result.get_solution_result()}); "
            f"fingertip {err * 1000:.1f} mm from {np.round(p_WT, 3).tolist()}"
        )
        if best is None or err < best.tip_error:
            best = IkResult(success=False, q=q_sol, reason=reason, tip_error=err)
    return best


@dataclass(frozen=True, kw_only=True)
class TrajectoryConfig:
    """Limits of the ruckig joint trajectories.

    Fields:
        velocity_scale: fraction of the arm's velocity limits used.
        max_acceleration: acceleration limit per joint (scalar or (n,)), rad/s^2, before scaling.
        max_jerk: jerk limit per joint (scalar or (n,)), rad/s^3, before scaling.
        acceleration_scale: fraction of ``max_acceleration`` and ``max_jerk`` used.
        sample_period: spacing of the samples, s.
    """

    velocity_scale: float = 0.5
    max_acceleration: float | tuple[float, ...] = 4.0
    max_jerk: float | tuple[float, ...] = 20.0
    acceleration_scale: float = 0.5
    sample_period: float = 0.005

    def __post_init__(self):
        for name in ("velocity_scale", "acceleration_scale"):
            value = float(getattr(self, name))
            if not 0 < value <= 1:
                raise ValueError(f"{name}: expected a fraction in (0, 1], got {value}")
        if not float(self.sample_period) > 0:
            raise ValueError(
                f"sample_period: expected a positive period in s, got {self.sample_period}"
            )


@dataclass(frozen=True)
class JointTrajectory:
    """A sampled joint trajectory (time from its own start).

    Fields:
        times: (T,) sample times from 0, s (increasing).
        q: (T, n) positions, rad.
        v: (T, n) velocities, rad/s.
        a: (T, n) accelerations, rad/s^2.
    """

    times: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray

    @property
    def duration(self) -> float:
        """The time of the last sample, s."""
        return float(self.times[-1])

    def value(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and accelerations at time ``t`` (linear interpolation).

        Times before 0 give the first sample, after the end the last one (at rest).
        """
        t = float(np.clip(t, 0.0, self.duration))
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 1))
        if k == len(self.times) - 1:
            return self.q[k].copy(), self.v[k].copy(), self.a[k].copy()
        w = (t - self.times[k]) / (self.times[k + 1] - self.times[k])
        return (
            (1 - w) * self.q[k] + w * self.q[k + 1],
            (1 - w) * self.v[k] + w * self.v[k + 1],
            (1 - w) * self.a[k] + w * self.a[k + 1],
        )


def plan_joint_trajectory(
    q_start,
    v_start,
    waypoints,
    *,
    velocity_limits,
    config: TrajectoryConfig | None = None,
) -> JointTrajectory:
    """Time-optimal, jerk-limited joint trajectory through waypoints (ruckig).

    Each segment starts where the previous one stopped (at rest), the first from
    ``q_start`` with velocity ``v_start``.

    Args:
        q_start: (n,) current positions, rad.
        v_start: (n,) current velocities, rad/s.
        waypoints: (k, n) or (n,) joint positions to pass through at rest, rad.
        velocity_limits: (n,) the arm's velocity limits, rad/s (scaled by the config).
        config: the trajectory limits.

    Returns:
        The sampled :class:`JointTrajectory`; it ends exactly at the last waypoint.

    Raises:
        ValueError: shapes, non-finite values, or ruckig refusing the input.
    """
    config = config or TrajectoryConfig()
    q0 = np.asarray(q_start, dtype=float)
    n = q0.shape[0] if q0.ndim == 1 else -1
    if q0.ndim != 1 or not np.all(np.isfinite(q0)):
        raise ValueError(f"q_start: expected finite (n,) positions, got {q_start}")
    v0 = np.asarray(v_start, dtype=float)
    if v0.shape != (n,) or not np.all(np.isfinite(v0)):
        raise ValueError(f"v_start: expected {n} finite velocities, got {v_start}")
    wps = np.atleast_2d(np.asarray(waypoints, dtype=float))
    if wps.ndim != 2 or wps.shape[1] != n or len(wps) == 0 or not np.all(np.isfinite(wps)):
        raise ValueError(f"waypoints: expected finite (k, {n}) positions, got shape {wps.shape}")
    vmax = np.asarray(velocity_limits, dtype=float)
    if vmax.shape != (n,) or not np.all(vmax > 0) or not np.all(np.isfinite(vmax)):
        raise ValueError(f"velocity_limits: expected {n} positive limits, got {velocity_limits}")
    amax = np.broadcast_to(np.asarray(config.max_acceleration, dtype=float), (n,))
    jmax = np.broadcast_to(np.asarray(config.max_jerk, dtype=float), (n,))
    otg = Ruckig(n)
    dt = float(config.sample_period)
    times, qs, vs, accs = [], [], [], []
    t_offset = 0.0
    q_cur, v_cur, a_cur = q0, v0, np.zeros(n)
    for target in wps:
        inp = InputParameter(n)
        inp.current_position = q_cur.tolist()
        inp.current_velocity = v_cur.tolist()
        inp.current_acceleration = a_cur.tolist()
        inp.target_position = target.tolist()
        inp.target_velocity = [0.0] * n
        inp.target_acceleration = [0.0] * n
        inp.max_velocity = (vmax * config.velocity_scale).tolist()
        inp.max_acceleration = (amax * config.acceleration_scale).tolist()
        inp.max_jerk = (jmax * config.acceleration_scale).tolist()
        traj = Trajectory(n)
        result = otg.calculate(inp, traj)
        if result not in (Result.Working, Result.Finished):
            raise ValueError(f"waypoints: ruckig could not plan a segment to {target}: {result}")
        duration = float(traj.duration)
        if duration <= 1e-9:
            if not times:
                times.append(0.0)
                qs.append(q_cur.tolist())
                vs.append(v_cur.tolist())
                accs.append(a_cur.tolist())
            q_cur, v_cur, a_cur = target.copy(), np.zeros(n), np.zeros(n)
            continue
        steps = max(1, int(np.ceil(duration / dt)))
        start = 0 if not times else 1
        for k in range(start, steps + 1):
            t = min(k * dt, duration)
            p, v, a = traj.at_time(t)
            times.append(t_offset + t)
            qs.append(p)
            vs.append(v)
            accs.append(a)
        t_offset += duration
        q_cur, v_cur, a_cur = target.copy(), np.zeros(n), np.zeros(n)
    q_arr = np.array(qs)
    q_arr[-1] = wps[-1]
    v_arr = np.array(vs)
    v_arr[-1] = 0.0
    return JointTrajectory(times=np.array(times), q=q_arr, v=v_arr, a=np.array(accs))


def piecewise_setpoint(segments, t: float) -> tuple[float, float]:
    """Travel along a path made of constant-speed segments, at time ``t``.

    Used for Cartesian set points that move fast in free space and slowly where contact
    is expected (the impact force grows with the speed at first touch).

    Args:
        segments: sequence of (length m >= 0, speed m/s > 0), in order.
        t: time since the start, s (clipped at 0).

    Returns:
        (travel, speed): the distance covered (m) and the current speed (m/s; 0 at the end).

    Raises:
        ValueError: a negative length or a non-positive speed.
    """
    travel = 0.0
    remaining = max(0.0, float(t))
    for length, speed in segments:
        length, speed = float(length), float(speed)
        if not (np.isfinite(length) and length >= 0):
            raise ValueError(f"segments: expected lengths >= 0 m, got {length}")
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"segments: expected speeds > 0 m/s, got {speed}")
        duration = length / speed
        if remaining < duration:
            return travel + speed * remaining, speed
        travel += length
        remaining -= duration
    return travel, 0.0


def piecewise_duration(segments) -> float:
    """Total time of :func:`piecewise_setpoint`'s segments, s."""
    return float(sum(float(length) / float(speed) for length, speed in segments))


def clear_pre_push_offset(
    points_W,
    p_contact_W,
    direction_W,
    *,
    offset: float,
    max_offset: float,
    radius: float,
    z_top: float,
    step: float = 0.005,
    allowance: float = 0.005,
) -> tuple[float, float | None]:
    """The smallest pre-push offset whose descent column is free of an object's points.

    The fingertip comes down vertically onto the pre-push point ``p_contact_W - offset *
    direction_W`` (its centre) from the height ``z_top``. A point of the object (e.g. a
    perceived point cloud, world frame) is in the way when it lies within ``radius``
    (fingertip radius plus a margin) of that vertical line horizontally and between
    ``allowance`` above the pre-push point and ``z_top``: the fingertip would land on it
    (a door frame's lintel in front of the door panel, a tricycle's frame over the wheel).
    Offsets from ``offset`` to ``max_offset`` in steps of ``step`` are tried in turn; the
    push then starts that much further back along the push direction.

    Args:
        points_W: (N, 3) points of the object in the world frame, m (N may be 0).
        p_contact_W: (3,) the contact point, m.
        direction_W: (3,) the push direction (its horizontal part is used), any length.
        offset: the planned distance from the contact point to the fingertip centre, m.
        max_offset: the largest offset to try, m (>= ``offset``).
        radius: horizontal clearance of the column, m (> 0).
        z_top: the top of the descent (the hover height), m.
        step: offset increment, m (> 0).
        allowance: points up to this high above the pre-push point do not count (the
            pushed link's own bottom edge and what it rests on), m.

    Returns:
        ``(offset, None)`` with the first clear offset, or ``(offset, z)`` with the input
        ``offset`` and the height z of the highest point in its column when no offset up
        to ``max_offset`` is clear.

    Raises:
        ValueError: bad shapes, non-finite values or out-of-range parameters.
    """
    points = np.asarray(points_W, dtype=float).reshape(-1, 3) if np.size(points_W) else None
    if points is not None and not np.all(np.isfinite(points)):
        raise ValueError("points_W: expected finite (N, 3) points")
    p_c = np.asarray(p_contact_W, dtype=float)
    d = np.asarray(direction_W, dtype=float)
    if p_c.shape != (3,) or d.shape != (3,) or not np.all(np.isfinite(np.r_[p_c, d])):
        raise ValueError(
            f"p_contact_W, direction_W: expected finite 3-vectors, got {p_contact_W}, {direction_W}"
        )
    norm = float(np.linalg.norm(d))
    if norm < 1e-9:
        raise ValueError(f"direction_W: expected a non-zero direction, got {direction_W}")
    d = d / norm
    for name, value in (("offset", offset), ("radius", radius), ("step", step)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}: expected a finite positive distance in m, got {value}")
    if not (np.isfinite(max_offset) and max_offset >= offset):
        raise ValueError(f"max_offset: expected a distance >= offset ({offset}), got {max_offset}")
    if not (np.isfinite(allowance) and allowance >= 0 and np.isfinite(z_top)):
        raise ValueError(f"allowance, z_top: expected finite values, got {allowance}, {z_top}")

    def highest_in_column(o: float) -> float | None:
        if points is None:
            return None
        p_pre = p_c - o * d
        horizontal = np.hypot(points[:, 0] - p_pre[0], points[:, 1] - p_pre[1])
        z = points[:, 2]
        inside = (horizontal < radius) & (z > p_pre[2] + allowance) & (z < z_top)
        return float(z[inside].max()) if np.any(inside) else None

    n = int(np.floor((max_offset - offset) / step + 1e-9))
    for k in range(n + 1):
        o = offset + k * step
        if highest_in_column(o) is None:
            return o, None
    return offset, highest_in_column(offset)
