"""A LeafSystem shell around the target-configuration MPC (:mod:`planning.target_mpc`).

It issues one :class:`~perception.evidence.PushCommand` at a time to the push controller:
when the previous interaction is done (the controller's ``done``), it waits
``replan_delay`` for the objects and perception to settle, reads the configuration
estimate, updates the push-efficiency estimate from the outcome (observed against
predicted joint motion), and plans the next push; it stops when the target is reached, the
budget is spent or the target is infeasible, and then outputs None. All the maths is in
:func:`planning.target_mpc.plan_push` and :func:`planning.target_mpc.update_after_push`.

.. pydrake_system::

    name: TargetConfigurationPlanner
    input_ports:
    - q_estimate
    - done
    - model (optional)
    - scene_points (optional)
    - observation (optional)
    output_ports:
    - command
    - status
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from planning.target_mpc import (
    MpcState,
    PushPlan,
    TargetModel,
    TargetMpcConfig,
    check_target,
    first_touch,
    plan_push,
    update_after_push,
)

__all__ = ["PlannerStatus", "TargetConfigurationPlanner", "TargetPlannerConfig"]


@dataclass(frozen=True, kw_only=True)
class TargetPlannerConfig:
    """Timing and budget of the planner system.

    Fields:
        update_period: period of the planner's update event, s.
        replan_delay: wait after the controller reports done before re-planning, s (the
            objects settle and perception updates its estimate).
        min_wait: a command counts as done without ``done`` ever going False when this
            long has passed since it was issued, s (a command the controller rejects or
            ignores leaves ``done`` True; its update period is 0.01 s).
        budget: the most pushes to make.
        mpc: the MPC parameters.
        touch_radius_m, touch_look_ahead_m: with ``scene_points`` connected, each planned
            contact point moves back along the push to the first surface those points
            show within ``touch_radius_m`` of the push line, up to ``touch_look_ahead_m``
            before it (:func:`planning.target_mpc.first_touch`: a handle standing out of
            the link's box would otherwise make the push that much longer); 0 look-ahead
            leaves it on the model's box.
    """

    update_period: float = 0.05
    replan_delay: float = 0.5
    min_wait: float = 0.2
    budget: int = 20
    mpc: TargetMpcConfig = field(default_factory=TargetMpcConfig)
    touch_radius_m: float = 0.018
    touch_look_ahead_m: float = 0.06

    def __post_init__(self):
        if not (math.isfinite(self.touch_radius_m) and self.touch_radius_m > 0):
            raise ValueError(
                f"touch_radius_m: expected a positive distance in m, got {self.touch_radius_m}"
            )
        if not (math.isfinite(self.touch_look_ahead_m) and self.touch_look_ahead_m >= 0):
            raise ValueError(
                f"touch_look_ahead_m: expected a distance >= 0 in m, got {self.touch_look_ahead_m}"
            )
        for name in ("update_period", "replan_delay", "min_wait"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0 or (name == "update_period" and v == 0):
                raise ValueError(f"{name}: expected a finite non-negative time in s, got {v}")
        if int(self.budget) != self.budget or self.budget < 0:
            raise ValueError(f"budget: expected an integer >= 0, got {self.budget}")


@dataclass(frozen=True, kw_only=True)
class PlannerStatus:
    """What the planner is doing (the ``status`` output).

    Fields:
        status: "waiting" (no usable estimate yet), "moving" (a push is under way or
            about to be planned), "reached", "infeasible" or "budget spent".
        message: a human-readable account.
        pushes: pushes issued so far.
        plan: the last plan (None before the first).
        efficiency: joint name -> estimated push efficiency.
    """

    status: str
    message: str
    pushes: int = 0
    plan: PushPlan | None = None
    efficiency: dict = field(default_factory=dict)


@dataclass(frozen=True)
class _State:
    """The planner's abstract state (replaced, never mutated).

    Fields:
        phase: "idle" (no command yet), "executing" (waiting for done), "settling"
            (done seen, waiting replan_delay) or "finished".
        mpc: the learning state (efficiencies, stalls, pushes).
        plan: the last plan; its command is on the output while executing.
        t_issue: time the current command was issued, s.
        seen_busy: True once ``done`` was False after the command was issued.
        t_done: time ``done`` was seen, s.
        status: the status output.
    """

    phase: str = "idle"
    mpc: MpcState = field(default_factory=MpcState)
    plan: PushPlan | None = None
    t_issue: float = 0.0
    seen_busy: bool = False
    t_done: float = 0.0
    status: PlannerStatus = field(
        default_factory=lambda: PlannerStatus(status="waiting", message="no estimate yet")
    )


class TargetConfigurationPlanner(LeafSystem):
    """Plans pushes that bring a discovered object's joints to a target configuration.

    Ports:
        q_estimate (input, abstract): the joint configuration estimate: a mapping joint name
            -> value (rad or m; floating body name -> 4x4 pose ``X_WB`` allowed, see
            :meth:`TargetModel.check_configuration`), or a vector in the order of
            ``joint_names``; None or unconnected while there is none.
        done (input, abstract bool): the push controller's ``done``.
        model (input, abstract, optional): a revised :class:`TargetModel` (None or
            unconnected: the one given to the constructor).
        scene_points (input, abstract, optional): (N, 3) world points of the surfaces the
            camera shows (e.g. ``ClearanceCloud``'s ``depth_points``): contacts whose
            fingertip path would meet one of them before the contact are avoided
            (:func:`planning.target_mpc.select_contact`), and the contact point moves to
            the first surface they show along the push (see :class:`TargetPlannerConfig`).
        observation (input, abstract, optional): the re-perception of the last push (the
            ``ConfigurationEstimator``'s ``observation``: ``t``, ``status``, ``details``);
            a push whose joint it says was not re-perceived teaches the planner nothing but
            the stall and how far it may have moved the joint unseen
            (:func:`planning.target_mpc.update_after_push`), and so does one with no
            observation newer than the push; unconnected, every estimate counts as
            observed.
        command (output, abstract): the :class:`PushCommand` to execute, or None (nothing
            to do: waiting, or finished).
        status (output, abstract): a :class:`PlannerStatus`.

    Args:
        model: the discovered model.
        target: a target string (e.g. ``"joint_0_1=90deg"``) or mapping joint name -> value.
        config: timing, budget and MPC parameters.

    Raises:
        ValueError: an invalid target (unknown joint: the message lists the model's joints;
            outside the observed range: the message gives the range; unparseable units).
    """

    def __init__(
        self,
        model: TargetModel,
        target,
        *,
        config: TargetPlannerConfig | None = None,
    ):
        super().__init__()
        if not isinstance(model, TargetModel):
            raise ValueError(f"model: expected a TargetModel, got {type(model).__name__}")
        config = config or TargetPlannerConfig()
        self._model = model
        self._config = config
        self._target = check_target(model, target)
        self._joint_names = tuple(model.joints)
        self._q_port = self.DeclareAbstractInputPort("q_estimate", AbstractValue.Make(object()))
        self._done_port = self.DeclareAbstractInputPort("done", AbstractValue.Make(False))
        self._model_port = self.DeclareAbstractInputPort("model", AbstractValue.Make(object()))
        self._scene_port = self.DeclareAbstractInputPort(
            "scene_points", AbstractValue.Make(object())
        )
        self._observation_port = self.DeclareAbstractInputPort(
            "observation", AbstractValue.Make(object())
        )
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(_State()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.update_period, 0.0, self._update)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        ticket = {self.abstract_state_ticket(self._state_index)}
        self.DeclareAbstractOutputPort(
            "command",
            lambda: AbstractValue.Make(object()),
            self._calc_command,
            prerequisites_of_calc=ticket,
        )
        self.DeclareAbstractOutputPort(
            "status",
            lambda: AbstractValue.Make(PlannerStatus(status="waiting", message="")),
            self._calc_status,
            prerequisites_of_calc=ticket,
        )

    @property
    def target(self) -> dict:
        """The validated target, joint name -> rad or m."""
        return dict(self._target)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The order of a vector-valued ``q_estimate``."""
        return self._joint_names

    def get_state(self, context) -> _State:
        """The planner's state in ``context`` (for logging and tests)."""
        return context.get_abstract_state(self._state_index).get_value()

    # ------------------------------------------------------------------ inputs

    def _current_model(self, context) -> TargetModel:
        if self._model_port.HasValue(context):
            value = self._model_port.Eval(context)
            if isinstance(value, TargetModel):
                return value
        return self._model

    def _estimate(self, context) -> tuple[dict | None, str]:
        if not self._q_port.HasValue(context):
            return None, "q_estimate is not connected"
        value = self._q_port.Eval(context)
        if value is None:
            return None, "no configuration estimate yet"
        if isinstance(value, Mapping):
            q = {str(k): v for k, v in value.items()}
        else:
            try:
                vector = np.asarray(value, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                return None, f"q_estimate: cannot read a {type(value).__name__}"
            if vector.shape != (len(self._joint_names),):
                return None, (
                    f"q_estimate: expected {len(self._joint_names)} values for "
                    f"{list(self._joint_names)}, got {vector.shape[0]}"
                )
            q = dict(zip(self._joint_names, vector.tolist(), strict=True))
        try:
            q = self._current_model(context).check_configuration(q)
        except ValueError as e:
            return None, f"q_estimate: {e}"
        missing = [k for k in self._target if k not in q]
        if missing:
            return None, f"no estimate yet for the target joints {missing}"
        return q, ""

    def _scene(self, context) -> np.ndarray | None:
        """The finite points on ``scene_points``, or None (unconnected, None, unusable)."""
        if not self._scene_port.HasValue(context):
            return None
        points = self._scene_port.Eval(context)
        if points is None:
            return None
        try:
            points = np.asarray(points, dtype=float).reshape(-1, 3)
        except (TypeError, ValueError):
            return None  # unusable evidence: the model's contact point stands
        return points[np.isfinite(points).all(axis=1)]

    def _touched(self, plan: PushPlan, points) -> PushPlan:
        """The plan with its contact point moved to the first surface ``points`` show."""
        c = self._config
        if c.touch_look_ahead_m <= 0 or plan.command is None or points is None:
            return plan
        command = first_touch(
            plan.command, points, radius=c.touch_radius_m, look_ahead=c.touch_look_ahead_m
        )
        return dataclasses.replace(plan, command=command)

    def _observed(self, s: _State, context) -> bool | None:
        """Whether the last push's joint was re-perceived (None: the input is unconnected)."""
        if not self._observation_port.HasValue(context) or s.plan is None:
            return None
        obs = self._observation_port.Eval(context)
        t = getattr(obs, "t", None)
        if t is None or not t >= s.t_issue:  # None, or the observation of an earlier push
            return False
        if getattr(obs, "status", "observed") != "observed":
            return False
        details = getattr(obs, "details", None) or {}
        record = details.get(s.plan.joint)
        return bool(record.get("observed", False)) if isinstance(record, Mapping) else False

    def _done(self, context) -> bool:
        return bool(self._done_port.Eval(context)) if self._done_port.HasValue(context) else False

    # ------------------------------------------------------------------ update

    def _update(self, context, state) -> EventStatus:
        s = self.get_state(context)
        new = self._next_state(s, context)
        if new is not s:
            state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    def _waiting(self, s: _State, message: str) -> _State:
        status = dataclasses.replace(s.status, message=message)
        if s.phase == "idle":
            status = dataclasses.replace(status, status="waiting")
        return dataclasses.replace(s, status=status)

    def _next_state(self, s: _State, context) -> _State:
        t = context.get_time()
        c = self._config
        if s.phase == "finished":
            return s
        if s.phase == "executing":
            if not self._done(context):
                return s if s.seen_busy else dataclasses.replace(s, seen_busy=True)
            if s.seen_busy or t - s.t_issue >= c.min_wait:
                return dataclasses.replace(s, phase="settling", t_done=t)
            return s
        if s.phase == "settling" and t - s.t_done < c.replan_delay:
            return s
        q, why = self._estimate(context)
        model = self._current_model(context)
        if q is None:
            return self._waiting(s, why)
        mpc = s.mpc
        if s.phase == "settling" and s.plan is not None:
            mpc = update_after_push(mpc, s.plan, q, c.mpc, observed=self._observed(s, context))
        scene = self._scene(context)
        try:
            plan = plan_push(
                model,
                q,
                self._target,
                mpc,
                c.mpc,
                budget_left=c.budget - mpc.pushes,
                scene_points_W=scene,
            )
        except ValueError as e:  # e.g. a revised model whose range excludes the target
            plan = PushPlan(status="infeasible", message=str(e), q=q, target=self._target)
        status = PlannerStatus(
            status=plan.status,
            message=plan.message,
            pushes=mpc.pushes + (plan.status == "moving"),
            plan=plan,
            efficiency=dict(mpc.efficiency),
        )
        if plan.status != "moving":
            return _State(phase="finished", mpc=mpc, plan=plan, status=status)
        plan = self._touched(plan, scene)
        status = dataclasses.replace(status, plan=plan)
        return _State(
            phase="executing", mpc=mpc, plan=plan, t_issue=t, seen_busy=False, status=status
        )

    # ------------------------------------------------------------------ outputs

    def _calc_command(self, context, output):
        s = self.get_state(context)
        command = s.plan.command if s.phase in ("executing", "settling") and s.plan else None
        output.set_value(command)

    def _calc_status(self, context, output):
        output.set_value(self.get_state(context).status)
