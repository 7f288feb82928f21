"""The force-limited push controller: approach, push, retract (one interaction per command).

A thin shell around :mod:`planning.arm_motion` (IK, ruckig) and :mod:`planning.impedance`
(the control laws). For each new :class:`~perception.evidence.PushCommand` it

1. checks the command (finite, the fingertip path above the table, within reach) and
   solves the IK for a *hover* pose above the pre-push point, the *pre-push* pose a few
   centimetres behind the contact point (opposite the push direction) and the pose at
   the end of the push; any failure rejects the command with the reason on ``status``
   and the arm holds still;
2. **approach**: follows a ruckig trajectory (current state -> hover pose) with
   joint-space PD shaped by the mass matrix plus gravity compensation, then descends to
   the pre-push point under the force-capped Cartesian impedance below (so landing on
   something on the way presses with at most ``max_force``; the null-space posture
   target moves with the set point from the hover to the pre-push configuration, so
   that the switch from the trajectory does not throw the fingertip off its line). A
   descent that lands (the fingertip still and behind the set point for
   ``landing_time``) pushes from there at once instead of letting the set point run on
   below it. Given the object's points
   (``object_points``), the pre-push point first moves back along the push until the
   descent passes none of them;
3. **push**: Cartesian impedance at the fingertip, the spring's set point moving along
   the push direction (slowly where first touch is expected, then faster), the force's
   norm capped at the command's ``max_force``, a null-space posture term toward the
   pre-push configuration (static projector: no fingertip force from it at rest); it ends
   when the fingertip has covered the distance or at a timeout. If the descent landed
   on something above the pre-push point, the push runs at the landing height;
4. **retract**: the impedance set point moves up, then back (capped at the command's
   force too); with ``park_q``, the arm then rises straight up above the objects and
   follows a ruckig trajectory to that posture (out of the camera's view, so that what
   the push did can be seen); then **done** (holds).

The phase machine lives in abstract state changed only in a periodic unrestricted
update event; the torque is computed from that state, the time and the arm state in a
periodic discrete update every ``control_period`` (4 ms) and held in between (with
``control_period=0`` it is computed whenever the output is evaluated). The controller
keeps its own plant context (``plant.CreateDefaultContext()``) and never writes into
the diagram's plant context. Nothing throws inside a simulation: a bad command is
reported on ``status``. A command equal to the last one seen is ignored (so a command
held on the input runs once); a new command arriving while an interaction is under way
waits until it is done.

.. pydrake_system::

    name: PushController
    input_ports:
    - arm.state
    - command
    - object_points
    output_ports:
    - torque
    - phase
    - phase_name
    - done
    - status
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from perception.evidence import PushCommand
from planning.arm_motion import (
    FingertipIkConfig,
    JointTrajectory,
    TrajectoryConfig,
    arm_joint_indices,
    arm_limits,
    clear_pre_push_offset,
    piecewise_duration,
    piecewise_setpoint,
    plan_joint_trajectory,
    solve_fingertip_ik,
)
from planning.clearance import transit_height
from planning.impedance import (
    cartesian_impedance_force,
    clip_torque,
    impedance_torque,
    joint_pd_torque,
    posture_along,
)

__all__ = ["Phase", "PushController", "PushControllerConfig"]


class Phase(enum.IntEnum):
    """The controller's phases (the value on the ``phase`` output)."""

    IDLE = 0
    APPROACH = 1
    PUSH = 2
    RETRACT = 3
    DONE = 4
    REJECTED = 5


@dataclass(frozen=True, kw_only=True)
class PushControllerConfig:
    """Parameters of the push controller.

    Fields:
        update_period: period of the phase-machine update event, s.
        control_period: period of the torque law, s: the torque is computed in a periodic
            discrete update and held in between (a zero-order hold, as a real robot's
            control loop; the plant's 2 ms step reads the held value). 0 computes the
            torque whenever the output is evaluated (direct feedthrough of the arm
            state: every plant step, and right away on fixed inputs in tests). 4 ms
            (250 Hz) halves the controller's share of the simulation time with the same
            pushes (benchmarks/station_rtf.py).
        tip_frame: the fingertip frame of the arm model (at the sphere centre).
        fingertip_radius: radius of the fingertip sphere, m.
        pre_push_offset: gap between the fingertip surface and the contact point at the
            pre-push pose, m.
        hover_height: the approach passes this far above the pre-push point, m.
        column_margin: with object points, the descent's column (fingertip radius plus
            this) must be free of them above the pre-push point, m.
        max_pre_push_offset: with object points, the pre-push gap grows from
            ``pre_push_offset`` up to this until the column is free, m.
        travel_height: lowest fingertip height of the hover pose above the table, m.
        hover_clearance: the hover pose is at least this far above twice the contact
            height (the top of a link pushed at half its height), m.
        approach_lift: the approach's joint trajectory passes through a pose this far
            above the hover pose (or as high as the fingertip starts, if higher) and then
            comes down to the hover pose, m (coming from the side, the arm swept through
            tall objects next to the hover point).
        transit_corridor, transit_clearance: with object points, the approach first rises
            straight up from where the fingertip starts to ``transit_clearance`` above the
            highest point within ``transit_corridor`` of the straight path to the hover
            point, and crosses at that height (:func:`planning.clearance.transit_height`:
            a fingertip left low in front of an open office door swept through the leaf to
            reach its far face, and pushed it open 16 degrees); where that pose is out of
            reach, the approach is planned as without points, m. The corridor is 12 cm,
            wider than the fingertip: the arm parked after a retract hides the part of a
            leaf next to the crossing, and the depth points and features show its top only
            8-10 cm away (benchmarks/tasks.py office_door seed 0: with 5 cm the crossing
            was at 0.242 m, under the 0.305 m leaf, which it swung 16 degrees open; with
            12 cm at 0.326 m, and the door was closed to 0.03 degrees in one push).
        min_tip_height: lowest allowed fingertip-centre height above the table, m.
        table_height: z of the table top, m.
        min_reach, max_reach: allowed horizontal distance of the fingertip path from the
            arm's base axis, m.
        q_nominal: the posture the IK prefers, rad.
        joint_kp, joint_kd: joint PD gains, shaped by the mass matrix, 1/s^2 and 1/s.
        cartesian_stiffness: fingertip spring stiffness along world x, y, z, N/m (stiffer
            vertically so that the fingertip does not ride up over a thin link's edge).
        cartesian_damping: fingertip damping along world x, y, z, N*s/m.
        posture_kp, posture_kd: null-space posture gains, shaped by the mass matrix
            (explicit joint damping is unstable on the light wrist links), 1/s^2 and 1/s.
        push_speed: speed of the spring set point along the push once in contact, m/s.
        contact_speed: speed of the set point where first touch is expected (the first
            ``pre_push_offset + contact_zone`` of the push, the last ``descent_contact_zone``
            of the descent): the impact force grows with the speed at first touch, m/s.
        contact_zone: see ``contact_speed``, m.
        descent_contact_zone: see ``contact_speed`` (thin links under the descent: the
            fingertip may land on one up to this high above the pre-push point), m.
        descend_speed: speed of the set point in the rest of the force-limited descent from
            the hover point to the pre-push point, m/s.
        descend_settle_time: time after the descent's end before the push starts (from the
            fingertip's height if it landed on something above the pre-push point), s.
        landing_lag, landing_speed: the descent has landed on something (and the push
            starts at once from where the fingertip is) when the fingertip is more than
            ``landing_lag`` behind the descent's set point (m; moving freely it lags about
            2 mm: damping 80 N*s/m at 0.05 m/s against 2000 N/m) and moves slower than
            ``landing_speed`` (m/s; with the posture target at the pre-push configuration
            from the switch on, the fingertip drifted 2-4 cm at up to 0.25 m/s there; it
            now follows the descent), both for ``landing_time`` (s; a drift's turning
            point is still only for an instant).
        push_tolerance: the push ends when the fingertip is this close to its goal, m.
        push_timeout_margin: extra time allowed beyond distance / speed, s.
        approach_tolerance: fingertip distance to the pre-push point that starts the push, m.
        approach_timeout_margin: extra time allowed beyond the trajectory duration, s.
        retract_height, retract_back: how far the retract lifts (first half of it) and
            then backs off against the push direction (second half), m.
        retract_duration: time of the retract motion, s.
        retract_max_force: force cap during the retract, N (never above the command's).
        park_q: None (the arm holds where the retract left it), or the joint positions
            (rad) the arm goes to after each retract, e.g. the station's initial posture,
            clear of the camera's view of the table: the arm parked above the object after
            a retract hides the links next to the one pushed from the camera (a planar
            chain's middle link, pushed, stayed hidden from the start of the push to its
            end, and its joint was read from the last link alone). The fingertip first
            rises straight up (the impedance's set point, at ``park_rise_speed``, m/s) to
            ``transit_clearance`` above the object points within ``transit_corridor`` of
            its way to the parked fingertip, as in the approach. The next approach first
            goes back to where the park began and is planned from there (from the parked
            posture, the way to the hover point swept an office door's leaf 18-20 deg).
        force_fraction: the fingertip force the impedance commands is capped at this
            fraction of the command's ``max_force`` (descent, push and retract): the arm's
            inertia adds to the commanded force at first touch, and when a pushed object
            rocks or sticks again after slipping (measured: a 2 kg cabinet pushed at
            mid-height rocks and adds about 6 N); the margin keeps the contact force
            within the cap (benchmarks/push_primitives.py).
        ik: the IK parameters.
        trajectory: the ruckig limits.
    """

    update_period: float = 0.01
    control_period: float = 0.004
    tip_frame: str = "pusher_tip"
    fingertip_radius: float = 0.015
    pre_push_offset: float = 0.015
    hover_height: float = 0.08
    column_margin: float = 0.005
    max_pre_push_offset: float = 0.06
    travel_height: float = 0.12
    hover_clearance: float = 0.05
    approach_lift: float = 0.1
    transit_corridor: float = 0.12
    transit_clearance: float = 0.05
    min_tip_height: float = 0.015
    table_height: float = 0.0
    min_reach: float = 0.25
    max_reach: float = 0.9
    q_nominal: tuple[float, ...] = (0.0, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0)
    joint_kp: float = 150.0
    joint_kd: float = 25.0
    cartesian_stiffness: tuple[float, float, float] = (600.0, 600.0, 2000.0)
    cartesian_damping: tuple[float, float, float] = (60.0, 60.0, 80.0)
    posture_kp: float = 25.0
    posture_kd: float = 10.0
    push_speed: float = 0.03
    contact_speed: float = 0.02
    contact_zone: float = 0.015
    descent_contact_zone: float = 0.04
    descend_speed: float = 0.05
    descend_settle_time: float = 0.3
    landing_lag: float = 0.01
    landing_speed: float = 0.01
    landing_time: float = 0.05
    push_tolerance: float = 0.005
    push_timeout_margin: float = 1.0
    approach_tolerance: float = 0.02
    approach_timeout_margin: float = 1.0
    retract_height: float = 0.08
    retract_back: float = 0.03
    retract_duration: float = 1.0
    retract_max_force: float = 30.0
    park_q: tuple[float, ...] | None = None
    park_rise_speed: float = 0.1
    force_fraction: float = 0.7
    ik: FingertipIkConfig = field(default_factory=FingertipIkConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float | int) and not isinstance(value, bool):
                if f.name == "table_height":
                    ok = np.isfinite(value)
                elif f.name == "control_period":
                    ok = np.isfinite(value) and value >= 0
                else:
                    ok = np.isfinite(value) and value > 0
                if not ok:
                    raise ValueError(f"{f.name}: expected a finite positive value, got {value}")
        for name in ("cartesian_stiffness", "cartesian_damping"):
            gains = np.asarray(getattr(self, name), dtype=float)
            if gains.shape != (3,) or not np.all(np.isfinite(gains)) or np.any(gains < 0):
                raise ValueError(f"{name}: expected 3 finite gains >= 0, got {getattr(self, name)}")
        if not self.force_fraction <= 1.0:
            raise ValueError(
                f"force_fraction: expected a value in (0, 1], got {self.force_fraction}"
            )
        if self.min_reach >= self.max_reach:
            raise ValueError(
                f"min_reach: expected less than max_reach ({self.max_reach}), got {self.min_reach}"
            )
        q = np.asarray(self.q_nominal, dtype=float)
        if q.ndim != 1 or not np.all(np.isfinite(q)):
            raise ValueError(f"q_nominal: expected finite joint positions, got {self.q_nominal}")
        if self.park_q is not None:
            q = np.asarray(self.park_q, dtype=float)
            if q.shape != np.shape(self.q_nominal) or not np.all(np.isfinite(q)):
                raise ValueError(
                    f"park_q: expected {len(self.q_nominal)} finite joint positions (rad) or "
                    f"None, got {self.park_q}"
                )


@dataclass(frozen=True)
class _Plan:
    """What an accepted command turns into (all world frame)."""

    command: PushCommand
    trajectory: JointTrajectory
    q_pre: np.ndarray
    q_hover: np.ndarray
    p_pre: np.ndarray
    p_hover: np.ndarray
    push_length: float
    pre_push_gap: float = 0.015


@dataclass(frozen=True)
class _State:
    """The controller's abstract state (replaced, never mutated)."""

    phase: Phase = Phase.IDLE
    t_phase: float = 0.0
    last_seen: object = None
    plan: _Plan | None = None
    q_hold: np.ndarray | None = None
    p_from: np.ndarray | None = None
    descending: bool = False
    t_stage: float = 0.0
    t_still: float = -1.0
    status: str = ""
    park: JointTrajectory | None = None
    rise_z: float | None = None
    unpark_q: np.ndarray | None = None  # where the park began: the next approach starts there


def _smoothstep(x: float) -> float:
    """0 below 0, 1 above 1, a smooth cubic in between."""
    w = float(np.clip(x, 0.0, 1.0))
    return w * w * (3 - 2 * w)


def _descent_lag(plan: _Plan, segments, t_stage: float, p_tip) -> float:
    """How far the fingertip ``p_tip`` is behind the descent's set point at ``t_stage``
    (measured along the descent from the hover to the pre-push point), m."""
    delta = plan.p_pre - plan.p_hover
    length = float(np.linalg.norm(delta))
    if length <= 0:
        return 0.0
    travel, _ = piecewise_setpoint(segments, t_stage)
    return travel - float(np.dot(np.asarray(p_tip) - plan.p_hover, delta / length))


def _same_command(a, b) -> bool:
    if a is b:
        return True
    if not isinstance(a, PushCommand) or not isinstance(b, PushCommand):
        return False
    return (
        np.array_equal(a.contact_point_W, b.contact_point_W)
        and np.array_equal(a.direction_W, b.direction_W)
        and a.distance == b.distance
        and a.max_force == b.max_force
        and a.link == b.link
        and a.action == b.action
    )


class PushController(LeafSystem):
    """Executes one :class:`PushCommand` at a time on a torque-controlled arm.

    Ports:
        arm.state (input, 2n vector): arm joint positions (rad) then velocities (rad/s).
        command (input, abstract): a :class:`PushCommand` or None (nothing to do).
        object_points (input, abstract, optional): an (N, 3) array of the pushed object's
            points in the world frame, m (a perceived point cloud, read when a command is
            planned), or None. With points the pre-push point moves back along the push
            until the fingertip's descent onto it passes none of them
            (:func:`~planning.arm_motion.clear_pre_push_offset`); unconnected or None,
            the descent is planned blind.
        torque (output, n vector): joint torques, N*m, within the effort limits.
        phase (output, 1 vector): the :class:`Phase` as a number.
        phase_name (output, abstract str): the phase's name in lower case.
        done (output, abstract bool): True once an interaction is over (done or rejected).
        status (output, abstract str): why the last command was rejected or cut short;
            empty when all went well.

    Args:
        plant: the finalized plant the arm lives in (the station's); only read.
        arm_instance: the arm's model instance.
        config: the controller parameters.

    Raises:
        ValueError: a plant that is not finalized, or an arm without the fingertip frame.
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        arm_instance: ModelInstanceIndex,
        *,
        config: PushControllerConfig | None = None,
    ):
        super().__init__()
        if not plant.is_finalized():
            raise ValueError("plant: expected a finalized MultibodyPlant")
        config = config or PushControllerConfig()
        if not plant.HasFrameNamed(config.tip_frame, arm_instance):
            raise ValueError(f"config.tip_frame: the arm has no frame named {config.tip_frame!r}")
        self._plant = plant
        self._arm = arm_instance
        self._config = config
        self._context = plant.CreateDefaultContext()
        self._ik_context = plant.CreateDefaultContext()
        self._q_idx, self._v_idx = arm_joint_indices(plant, arm_instance)
        self._n = len(self._q_idx)
        self._limits = arm_limits(plant, arm_instance)
        self._tip = plant.GetFrameByName(config.tip_frame, arm_instance)
        self._q_nominal = np.asarray(config.q_nominal, dtype=float)
        if self._q_nominal.shape != (self._n,):
            raise ValueError(
                f"config.q_nominal: expected {self._n} joint positions, got {config.q_nominal}"
            )

        n = self._n
        self._state_port = self.DeclareVectorInputPort("arm.state", 2 * n)
        self._command_port = self.DeclareAbstractInputPort("command", AbstractValue.Make(object()))
        self._points_port = self.DeclareAbstractInputPort(
            "object_points", AbstractValue.Make(object())
        )
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(_State()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.update_period, 0.0, self._update)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        state_ticket = self.abstract_state_ticket(self._state_index)
        if config.control_period > 0:
            # The torque law runs at its own rate; the output is the held torque.
            self._torque_state = self.DeclareDiscreteState(n)
            self.DeclarePeriodicDiscreteUpdateEvent(config.control_period, 0.0, self._update_torque)
            self.DeclareInitializationDiscreteUpdateEvent(self._update_torque)
            self._torque_port = self.DeclareStateOutputPort("torque", self._torque_state)
        else:
            self._torque_state = None
            self._torque_port = self.DeclareVectorOutputPort(
                "torque",
                n,
                self._calc_torque,
                prerequisites_of_calc={
                    state_ticket,
                    self.input_port_ticket(self._state_port.get_index()),
                    self.time_ticket(),
                },
            )
        self.DeclareVectorOutputPort(
            "phase", 1, self._calc_phase, prerequisites_of_calc={state_ticket}
        )
        self.DeclareAbstractOutputPort(
            "phase_name",
            lambda: AbstractValue.Make(""),
            self._calc_phase_name,
            prerequisites_of_calc={state_ticket},
        )
        self.DeclareAbstractOutputPort(
            "done",
            lambda: AbstractValue.Make(False),
            self._calc_done,
            prerequisites_of_calc={state_ticket},
        )
        self.DeclareAbstractOutputPort(
            "status",
            lambda: AbstractValue.Make(""),
            self._calc_status,
            prerequisites_of_calc={state_ticket},
        )

    # ------------------------------------------------------------------ helpers

    @property
    def config(self) -> PushControllerConfig:
        """The controller's parameters."""
        return self._config

    def get_state(self, context) -> _State:
        """The phase-machine state in ``context`` (for logging and tests)."""
        return context.get_abstract_state(self._state_index).get_value()

    def _read(self, context) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(self._state_port.Eval(context), dtype=float)
        return x[: self._n], x[self._n :]

    def _command(self, context):
        if not self._command_port.HasValue(context):
            return None
        return self._command_port.Eval(context)

    def _points(self, context):
        """The object points on the input: an (N, 3) array, None (none given), or the
        reason (a str) they cannot be used."""
        if not self._points_port.HasValue(context):
            return None
        points = self._points_port.Eval(context)
        if points is None:
            return None
        try:
            points = np.asarray(points, dtype=float)
        except (TypeError, ValueError):
            return f"object_points: expected an (N, 3) array, got {type(points).__name__}"
        if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
            return f"object_points: expected finite (N, 3) points, got shape {points.shape}"
        return points

    def _set_arm(self, q, v=None):
        self._plant.SetPositions(self._context, self._arm, q)
        if v is not None:
            self._plant.SetVelocities(self._context, self._arm, v)

    def _tip_velocity(self, q, v) -> np.ndarray:
        self._set_arm(q, v)
        world = self._plant.world_frame()
        J = self._plant.CalcJacobianTranslationalVelocity(
            self._context, JacobianWrtVariable.kV, self._tip, np.zeros(3), world, world
        )[:, self._v_idx]
        return J @ v

    def _tip_position(self, q) -> np.ndarray:
        self._set_arm(q)
        return self._plant.CalcRelativeTransform(
            self._context, self._plant.world_frame(), self._tip
        ).translation()

    # ------------------------------------------------------------------ planning

    def _descent_segments(self, plan: _Plan) -> list[tuple[float, float]]:
        c = self._config
        length = float(np.linalg.norm(plan.p_pre - plan.p_hover))
        slow = min(length, c.descent_contact_zone)
        return [(length - slow, c.descend_speed), (slow, c.contact_speed)]

    def _push_segments(self, plan: _Plan) -> list[tuple[float, float]]:
        c = self._config
        slow = min(plan.push_length, plan.pre_push_gap + c.contact_zone)
        return [(slow, c.contact_speed), (plan.push_length - slow, c.push_speed)]

    def _plan(self, command, q, v, points=None, via=None) -> tuple[_Plan | None, str]:
        """Turns a command into a plan, or returns (None, reason). With ``via`` (joint
        positions) the arm goes there first and the approach is planned from there."""
        c = self._config
        q_now, v_now = q, v
        if via is not None:
            q, v = np.asarray(via, dtype=float), np.zeros_like(np.asarray(v, dtype=float))
        if not isinstance(command, PushCommand):
            return None, f"command: expected a PushCommand, got {type(command).__name__}"
        if isinstance(points, str):
            return None, points
        p_c = np.asarray(command.contact_point_W, dtype=float)
        d = np.asarray(command.direction_W, dtype=float)
        if not (np.all(np.isfinite(p_c)) and np.all(np.isfinite(d))):
            return None, "command: non-finite contact point or direction"
        if not (np.isfinite(command.distance) and np.isfinite(command.max_force)):
            return None, "command: non-finite distance or max_force"
        norm = float(np.linalg.norm(d))
        if norm < 1e-9:
            return None, "command: zero push direction"
        d = d / norm
        gap = c.pre_push_offset
        p_pre = p_c - (c.fingertip_radius + gap) * d
        if points is not None and len(points):
            # Move the pre-push point back until the descent onto it is clear of the
            # object's points (else keep it: the descent may land, see the approach).
            offset, _ = clear_pre_push_offset(
                points,
                p_c,
                d,
                offset=c.fingertip_radius + gap,
                max_offset=c.fingertip_radius + max(gap, c.max_pre_push_offset),
                radius=c.fingertip_radius + c.column_margin,
                z_top=self._hover_z(p_pre, p_c) + c.fingertip_radius,
            )
            gap = offset - c.fingertip_radius
            p_pre = p_c - offset * d
        p_end = p_c + (command.distance - c.fingertip_radius) * d
        z_min = c.table_height + c.min_tip_height
        for name, p in (("pre-push point", p_pre), ("push end point", p_end)):
            if p[2] < z_min - 1e-9:
                return None, (
                    f"command: the fingertip {name} {np.round(p, 3).tolist()} is below the "
                    f"lowest fingertip height {z_min:.3f} m"
                )
            r = float(np.hypot(p[0], p[1]))
            if not c.min_reach <= r <= c.max_reach:
                return None, (
                    f"command: unreachable, the fingertip {name} is {r:.3f} m from the arm's "
                    f"base axis (allowed {c.min_reach}..{c.max_reach} m)"
                )
        # Hover above the pushed link: the primitives put the contact halfway between the
        # link's bottom and top, so its top is at most twice the contact height.
        p_hover = p_pre.copy()
        p_hover[2] = self._hover_z(p_pre, p_c)
        # The approach first rises to a pose above the hover point (at least as high as
        # the fingertip starts), then comes down to it: it reaches the hover from above,
        # not through the side of a tall object next to it.
        # Where that pose is out of reach (a fingertip left high above a far link), lower
        # it to approach_lift above the hover, then leave the rise out.
        lifted = p_hover[2] + c.approach_lift
        start = self._tip_position(q)
        z_transit = None
        if points is not None and len(points):
            z_transit = transit_height(
                points,
                start,
                p_hover,
                corridor=c.transit_corridor,
                clearance=c.transit_clearance,
            )
        above_z = [max(lifted, float(start[2]), -np.inf if z_transit is None else z_transit)]
        above_z += [z for z in (lifted, p_hover[2]) if z < above_z[-1] - 1e-9]
        ik = c.ik
        solutions = []

        def solve(p, seed):
            # The tool leans (if at all) toward the push, so that the rod above the
            # fingertip stays off the face being pushed; else anywhere within the tilt.
            for lean in (d, None):
                result = solve_fingertip_ik(
                    self._plant,
                    self._ik_context,
                    self._arm,
                    p,
                    q_seed=seed,
                    q_nominal=self._q_nominal if not solutions else solutions[-1],
                    config=ik,
                    lean_W=lean,
                )
                if result.success:
                    break
            return result

        for z in above_z:
            p_above = np.array([p_hover[0], p_hover[1], z])
            result = solve(p_above, q)
            if result.success:
                break
        if not result.success:
            return None, f"above hover pose: {result.reason}"
        q_lift = None
        if z_transit is not None and z >= z_transit - 1e-9 and start[2] < z - 1e-3:
            # Straight up first, so that the crossing starts above the objects.
            lift = solve(np.array([start[0], start[1], z]), q)
            q_lift = lift.q if lift.success else None
        solutions.append(result.q)
        rise = z > p_hover[2] + 1e-9
        for name, p in (("hover", p_hover), ("pre-push", p_pre), ("push end", p_end)):
            result = solve(p, solutions[-1])
            if not result.success:
                return None, f"{name} pose: {result.reason}"
            solutions.append(result.q)
        q_above, q_hover, q_pre, _ = solutions
        waypoints = [q_above, q_hover] if rise else [q_hover]
        if q_lift is not None:
            waypoints.insert(0, q_lift)
        if via is not None:
            waypoints.insert(0, q)
        try:
            trajectory = plan_joint_trajectory(
                q_now,
                v_now,
                waypoints,
                velocity_limits=self._limits.velocity,
                config=c.trajectory,
            )
        except ValueError as e:
            return None, f"trajectory: {e}"
        plan = _Plan(
            command=command,
            trajectory=trajectory,
            q_pre=q_pre,
            q_hover=q_hover,
            p_pre=p_pre,
            p_hover=p_hover,
            push_length=float(np.dot(p_end - p_pre, d)),
            pre_push_gap=float(gap),
        )
        return plan, ""

    def _hover_z(self, p_pre, p_c) -> float:
        c = self._config
        return max(
            p_pre[2] + c.hover_height,
            c.table_height + c.travel_height,
            c.table_height + 2.0 * (p_c[2] - c.table_height) + c.hover_clearance,
        )

    # ------------------------------------------------------------------ events

    def _update(self, context, state) -> EventStatus:
        s = self.get_state(context)
        new = self._next_state(s, context)
        if new is not s:
            state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    def _next_state(self, s: _State, context) -> _State:
        c = self._config
        t = context.get_time()
        q, v = self._read(context)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            return s
        elapsed = t - s.t_phase
        replace = dataclasses.replace
        if s.phase in (Phase.IDLE, Phase.DONE, Phase.REJECTED):
            if s.q_hold is None:
                s = replace(s, q_hold=q.copy())
            command = self._command(context)
            if command is None or _same_command(command, s.last_seen):
                return s
            plan, reason = self._plan(command, q, v, self._points(context), via=s.unpark_q)
            if plan is None:
                return replace(
                    s,
                    phase=Phase.REJECTED,
                    t_phase=t,
                    last_seen=command,
                    plan=None,
                    q_hold=q.copy(),
                    status=reason,
                )
            return _State(
                phase=Phase.APPROACH, t_phase=t, last_seen=command, plan=plan, q_hold=None
            )
        plan = s.plan
        if s.phase == Phase.APPROACH:
            p = self._tip_position(q)
            if not s.descending:
                # Joint-space trajectory to the hover pose above the pre-push point.
                if (
                    elapsed >= plan.trajectory.duration
                    and np.linalg.norm(p - plan.p_hover) <= c.approach_tolerance
                ):
                    # p_from: where the descent starts (within approach_tolerance of
                    # the hover point), for the landing test.
                    return replace(s, descending=True, t_stage=t, p_from=p.copy(), t_still=-1.0)
                if elapsed > plan.trajectory.duration + c.approach_timeout_margin:
                    return replace(
                        s,
                        phase=Phase.RETRACT,
                        t_phase=t,
                        p_from=p,
                        status=(
                            f"approach: the fingertip stayed "
                            f"{np.linalg.norm(p - plan.p_hover):.3f} m from the hover point"
                        ),
                    )
                return s
            # Force-limited descent to the pre-push point; if something is in the way the
            # fingertip lands on it (at most max_force) and the push starts from there.
            segments = self._descent_segments(plan)
            descent = piecewise_duration(segments)
            in_stage = t - s.t_stage
            # The lag the fingertip had when the descent started (it may start up to
            # approach_tolerance behind the hover point) does not count as landing.
            start_lag = max(0.0, _descent_lag(plan, segments, 0.0, s.p_from))
            lag = _descent_lag(plan, segments, in_stage, p) - start_lag
            still = (
                lag > c.landing_lag and np.linalg.norm(self._tip_velocity(q, v)) < c.landing_speed
            )
            if not still and s.t_still >= 0:
                return replace(s, t_still=-1.0)
            if still and s.t_still < 0:
                return replace(s, t_still=t)
            if still and t - s.t_still >= c.landing_time - 1e-9:
                # Landed: the set point would run on below the blocked fingertip, and when
                # the fingertip slipped off the obstacle's edge the arm fell onto what lay
                # below (an impact of 55 N on the office door, 190-300 N on the tricycle,
                # cap 15 N). Push from the landing point at once.
                return replace(
                    s,
                    phase=Phase.PUSH,
                    t_phase=t,
                    p_from=p.copy(),
                    status=(
                        f"approach: blocked {np.linalg.norm(p - plan.p_pre):.3f} m from the "
                        "pre-push point; pushed from there"
                    ),
                )
            if in_stage < descent + c.descend_settle_time:
                return s
            # Settled. If the fingertip landed on something (e.g. another link) above the
            # pre-push point, push at the landing height instead of pressing down on it.
            p_from = plan.p_pre.copy()
            p_from[2] = max(p_from[2], p[2])
            status = ""
            if np.linalg.norm(p - plan.p_pre) > c.approach_tolerance:
                status = (
                    f"approach: blocked {np.linalg.norm(p - plan.p_pre):.3f} m from the "
                    "pre-push point; pushed from there"
                )
                p_from = p.copy()
            return replace(s, phase=Phase.PUSH, t_phase=t, p_from=p_from, status=status)
        if s.phase == Phase.PUSH:
            p = self._tip_position(q)
            d = plan.command.direction_W
            progress = float(np.dot(p - s.p_from, d))
            if progress >= plan.push_length - c.push_tolerance:
                return replace(s, phase=Phase.RETRACT, t_phase=t, p_from=p)
            if elapsed > piecewise_duration(self._push_segments(plan)) + c.push_timeout_margin:
                return replace(
                    s,
                    phase=Phase.RETRACT,
                    t_phase=t,
                    p_from=p,
                    status=(
                        f"push: timed out after {progress:.3f} of {plan.push_length:.3f} m "
                        "(blocked or force-capped)"
                    ),
                )
            return s
        if s.phase == Phase.RETRACT and s.park is not None:
            if t - s.t_stage >= s.park.duration + 0.2:
                return replace(
                    s,
                    phase=Phase.DONE,
                    t_phase=t,
                    q_hold=q.copy(),
                    park=None,
                    unpark_q=np.asarray(s.park.q[0], dtype=float).copy(),
                )
            return s
        rising = s.phase == Phase.RETRACT and s.rise_z is not None
        if rising and t - s.t_stage < self._rise_duration(s) + 0.2:
            return s
        if rising or (s.phase == Phase.RETRACT and elapsed >= c.retract_duration + 0.2):
            if c.park_q is None:
                return replace(s, phase=Phase.DONE, t_phase=t, q_hold=q.copy())
            p = self._tip_position(q)
            if not rising:
                # Straight up first (the impedance's set point), above the objects in the
                # way to the parked fingertip.
                points = self._points(context)
                z = None
                if points is not None and len(points):
                    z = transit_height(
                        points,
                        p,
                        self._tip_position(np.asarray(c.park_q, dtype=float)),
                        corridor=c.transit_corridor,
                        clearance=c.transit_clearance,
                    )
                if z is not None and z > p[2] + 1e-3:
                    return replace(s, rise_z=float(z), p_from=p.copy(), t_stage=t)
            try:
                park = plan_joint_trajectory(
                    q,
                    v,
                    [np.asarray(c.park_q, dtype=float)],
                    velocity_limits=self._limits.velocity,
                    config=c.trajectory,
                )
            except ValueError as e:
                status = f"{s.status}; " if s.status else ""
                return replace(
                    s,
                    phase=Phase.DONE,
                    t_phase=t,
                    q_hold=q.copy(),
                    rise_z=None,
                    status=f"{status}park: {e}; held after the retract",
                )
            return replace(s, park=park, t_stage=t)
        return s

    def _rise_duration(self, s: _State) -> float:
        """Time of the straight rise before the park, s."""
        return max(0.0, s.rise_z - float(s.p_from[2])) / self._config.park_rise_speed

    # ------------------------------------------------------------------ outputs

    def _calc_torque(self, context, output):
        output.SetFromVector(self._torque(context))

    def _update_torque(self, context, discrete_state) -> EventStatus:
        discrete_state.get_mutable_vector(self._torque_state).SetFromVector(self._torque(context))
        return EventStatus.Succeeded()

    def _torque(self, context) -> np.ndarray:
        """The joint torques (N*m) of the control law at ``context``, clipped."""
        c = self._config
        s = self.get_state(context)
        q, v = self._read(context)
        n = self._n
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            return np.zeros(n)
        plant, ctx = self._plant, self._context
        self._set_arm(q, v)
        g = -plant.CalcGravityGeneralizedForces(ctx)[self._v_idx]
        M = plant.CalcMassMatrix(ctx)[np.ix_(self._v_idx, self._v_idx)]
        t = context.get_time() - s.t_phase
        if (s.phase == Phase.APPROACH and not s.descending) or (
            s.phase == Phase.RETRACT and s.park is not None
        ):
            trajectory = s.plan.trajectory if s.phase == Phase.APPROACH else s.park
            if s.phase == Phase.RETRACT:
                t = context.get_time() - s.t_stage
            q_d, v_d, a_d = trajectory.value(t)
            tau = joint_pd_torque(
                q, v, q_d, v_d, kp=c.joint_kp, kd=c.joint_kd, gravity_torque=g, M=M, a_desired=a_d
            )
        elif s.phase in (Phase.APPROACH, Phase.PUSH, Phase.RETRACT):
            world = plant.world_frame()
            J = plant.CalcJacobianTranslationalVelocity(
                ctx, JacobianWrtVariable.kV, self._tip, np.zeros(3), world, world
            )[:, self._v_idx]
            p = plant.CalcRelativeTransform(ctx, world, self._tip).translation()
            v_tip = J @ v
            d = s.plan.command.direction_W
            if s.phase == Phase.APPROACH:
                delta = s.plan.p_pre - s.plan.p_hover
                length = float(np.linalg.norm(delta))
                tau_s = context.get_time() - s.t_stage
                unit = delta / length if length > 0 else np.zeros(3)
                travel, speed = piecewise_setpoint(self._descent_segments(s.plan), tau_s)
                p_d = s.plan.p_hover + travel * unit
                v_d = speed * unit
                # The posture target moves with the set point from the hover to the
                # pre-push configuration: held at the pre-push configuration from the
                # switch on, the posture term threw the fingertip 3.7 cm off the hover
                # point and back (office door: the rod hit the door post, 25.6 N).
                q_posture = posture_along(
                    s.plan.q_hover, s.plan.q_pre, travel / length if length > 0 else 1.0
                )
                max_force = c.force_fraction * s.plan.command.max_force
            elif s.phase == Phase.PUSH:
                travel, speed = piecewise_setpoint(self._push_segments(s.plan), t)
                p_d = s.p_from + travel * d
                v_d = speed * d
                max_force = c.force_fraction * s.plan.command.max_force
                q_posture = s.plan.q_pre
            elif s.rise_z is not None:
                # The straight rise before the park.
                w = _smoothstep((context.get_time() - s.t_stage) / self._rise_duration(s))
                p_d = s.p_from + w * np.array([0.0, 0.0, s.rise_z - s.p_from[2]])
                v_d = np.zeros(3)
                max_force = min(c.retract_max_force, c.force_fraction * s.plan.command.max_force)
                q_posture = s.plan.q_pre
            else:
                # Up first, then back off (a fingertip hooked behind a handle rises out of
                # the gap before it moves toward the face); never pressing harder than the
                # command allows.
                w_up = _smoothstep(t / (0.5 * c.retract_duration))
                w_back = _smoothstep(t / (0.5 * c.retract_duration) - 1.0)
                p_d = s.p_from + w_up * np.array([0.0, 0.0, c.retract_height])
                p_d = p_d - w_back * c.retract_back * d
                v_d = np.zeros(3)
                max_force = min(c.retract_max_force, c.force_fraction * s.plan.command.max_force)
                q_posture = s.plan.q_pre
            F = cartesian_impedance_force(
                p,
                v_tip,
                p_d,
                stiffness=c.cartesian_stiffness,
                damping=c.cartesian_damping,
                max_force=max_force,
                v_desired_W=v_d,
            )
            posture = M @ (c.posture_kp * (q_posture - q) - c.posture_kd * v)
            # The static projector: the posture torque makes no fingertip force at rest, so
            # the contact force stays within the cap while the fingertip is blocked.
            tau = impedance_torque(J, F, g, posture_torque=posture)
        else:
            q_hold = q if s.q_hold is None else s.q_hold
            tau = joint_pd_torque(
                q, v, q_hold, np.zeros(n), kp=c.joint_kp, kd=c.joint_kd, gravity_torque=g, M=M
            )
        return clip_torque(tau, self._limits.effort)

    def _calc_phase(self, context, output: BasicVector):
        output.SetAtIndex(0, float(int(self.get_state(context).phase)))

    def _calc_phase_name(self, context, output):
        output.set_value(self.get_state(context).phase.name.lower())

    def _calc_done(self, context, output):
        output.set_value(self.get_state(context).phase in (Phase.DONE, Phase.REJECTED))

    def _calc_status(self, context, output):
        output.set_value(self.get_state(context).status)
