"""The ConfigurationEstimator LeafSystem: a discovered object's configuration, re-perceived.

It closes the manipulation loop on the camera inside one diagram. It watches the push
controller's phase; for each interaction it restarts the feature tracker (its
``interaction`` output) when the interaction starts and again when the push phase begins,
keeps the approach's tracks, and when the controller is done registers the discovered model
to the tracks of both windows (:func:`planning.reperception.observe_interaction`): the new
configuration estimate goes out on ``q_estimate`` for the
:class:`~systems.target_configuration_planner.TargetConfigurationPlanner`. All the maths is
in :mod:`planning.reperception`.

.. pydrake_system::

    name: ConfigurationEstimator
    input_ports:
    - tracks
    - phase
    - command (optional)
    - view (optional)
    output_ports:
    - q_estimate
    - interaction
    - object_points
    - observation
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from perception.evidence import CameraView, FeatureTracks, PushCommand
from planning.reperception import ReperceptionConfig, observe_interaction, pushed_body
from planning.target_mpc import TargetModel
from systems.push_controller import Phase

__all__ = ["ConfigurationEstimator", "ConfigurationObservation"]

_ACTIVE = (Phase.APPROACH, Phase.PUSH, Phase.RETRACT)


@dataclass(frozen=True, kw_only=True)
class ConfigurationObservation:
    """The re-perception of one interaction (the ``observation`` output).

    Fields:
        interaction: the interaction's number (1, 2, ...).
        status: "observed" (the tracks were registered), "rejected" (the controller refused
            the command: nothing moved) or "failed" (the tracks could not be used; see
            ``message``).
        message: a human-readable account.
        t: the time the interaction ended, s.
        q_before, q_after: the estimates before and after.
        details: per joint or floating body, :func:`planning.reperception.observe_change`'s
            details (``observed``, ``features``, ``inliers``, ``rms_m``, ...).
        pushed: the model body the command named, or None.
        num_features: the push window's tracked features.
    """

    interaction: int
    status: str
    message: str
    t: float
    q_before: dict
    q_after: dict
    details: dict = field(default_factory=dict)
    pushed: str | None = None
    num_features: int = 0


@dataclass(frozen=True)
class _State:
    """The estimator's abstract state (replaced, never mutated).

    Fields:
        window: "idle" (between interactions), "approach" or "push".
        count: interactions started so far.
        t_window: time the current window began, s.
        approach: the approach window's tracks (None before the push phase or when the
            tracker did not restart in time).
        pushed: the model body the current command names, or None.
        q: the configuration estimate.
        points: (M, 3) the model's surface points at ``q``, or None.
        observation: the last interaction's re-perception, or None.
    """

    window: str
    count: int
    t_window: float
    approach: FeatureTracks | None
    pushed: str | None
    q: dict
    points: np.ndarray | None
    observation: ConfigurationObservation | None


class ConfigurationEstimator(LeafSystem):
    """Re-perceives the discovered model's configuration after each push.

    Ports:
        tracks (input, abstract): the :class:`~perception.evidence.FeatureTracks` of the
            tracker, with depth (``xyz``) and the camera pose (``X_WC``).
        phase (input, vector of 1): the push controller's ``phase``
            (:class:`~systems.push_controller.Phase`).
        command (input, abstract, optional): the :class:`PushCommand` being executed (its
            ``link`` names the pushed model body; a push on a light floating parent is
            then fitted from the parent's side).
        view (input, abstract, optional): the tracker's last
            :class:`~perception.evidence.CameraView` (``FeatureTracker``'s ``view``): each
            interaction is then also read from its first frame to the view at its end
            (the features the arm hid, found again; ``ReperceptionConfig.find_again``).
        q_estimate (output, abstract): joint name -> value (rad or m); floating body name ->
            (4, 4) ``X_WB``.
        interaction (output, abstract int): for the tracker's ``interaction`` input: it
            changes when interaction ``k`` starts (to ``2k + 1``) and when its push phase
            begins (``2k + 2``, kept until the next interaction), so each window is tracked
            from fresh features.
        object_points (output, abstract): (M, 3) points on the model's link boxes at the
            current estimate, for the controller's descent clearance (None when
            ``model_clearance_m`` is 0).
        observation (output, abstract): the last :class:`ConfigurationObservation`, or None.

    Too little evidence (a link with too few features, tracks without depth) is a normal
    state: the joint keeps its value and the observation says why; nothing throws.

    Args:
        model: the discovered :class:`~planning.target_mpc.TargetModel`.
        q0: the configuration estimate at the start (model coordinates; missing joints 0,
            missing floating bodies at the model's pose).
        config: the re-perception parameters.
        update_period: period of the update event, s (the planner re-plans
            ``replan_delay`` after the controller is done: this must be shorter).
    """

    def __init__(
        self,
        model: TargetModel,
        q0: Mapping | None = None,
        *,
        config: ReperceptionConfig | None = None,
        update_period: float = 0.05,
    ):
        super().__init__()
        if not isinstance(model, TargetModel):
            raise ValueError(f"model: expected a TargetModel, got {type(model).__name__}")
        if not (math.isfinite(update_period) and update_period > 0):
            raise ValueError(f"update_period: expected a positive time in s, got {update_period}")
        config = config or ReperceptionConfig()
        if not isinstance(config, ReperceptionConfig):
            raise ValueError(f"config: expected a ReperceptionConfig, got {type(config).__name__}")
        self._model = model
        self._config = config
        q = dict(model.check_configuration(dict(q0 or {})))
        for name in model.joints:
            q.setdefault(name, 0.0)
        model.set_configuration(q)
        for name in model.floating_bodies:
            q.setdefault(name, model.body_pose_W(name).GetAsMatrix4())
        initial = _State(
            window="idle",
            count=0,
            t_window=0.0,
            approach=None,
            pushed=None,
            q=q,
            points=self._points(q),
            observation=None,
        )
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(object()))
        self._phase = self.DeclareVectorInputPort("phase", 1)
        self._command = self.DeclareAbstractInputPort("command", AbstractValue.Make(object()))
        self._view = self.DeclareAbstractInputPort("view", AbstractValue.Make(object()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclarePeriodicUnrestrictedUpdateEvent(update_period, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._state)}

        def output(name, default, calc):
            self.DeclareAbstractOutputPort(
                name, lambda: AbstractValue.Make(default), calc, prerequisites_of_calc=ticket
            )

        output("q_estimate", {}, lambda c, o: o.set_value(dict(self.get_state(c).q)))
        output("interaction", 0, self._calc_interaction)
        output("object_points", object(), lambda c, o: o.set_value(self.get_state(c).points))
        output("observation", object(), lambda c, o: o.set_value(self.get_state(c).observation))

    def get_state(self, context) -> _State:
        """The estimator's state in ``context`` (for logging and tests)."""
        return context.get_abstract_state(self._state).get_value()

    def _points(self, q: dict) -> np.ndarray | None:
        if self._config.model_clearance_m <= 0:
            return None
        self._model.set_configuration(q)
        return self._model.surface_points_W(self._config.model_clearance_m)

    def _calc_interaction(self, context, output) -> None:
        s = self.get_state(context)
        output.set_value(2 * s.count + 1 if s.window == "approach" else 2 * s.count + 2)

    # ------------------------------------------------------------------ update

    def _read_tracks(self, context) -> FeatureTracks | None:
        if not self._tracks.HasValue(context):
            return None
        value = self._tracks.Eval(context)
        return value if isinstance(value, FeatureTracks) else None

    def _pushed(self, context) -> str | None:
        if not self._command.HasValue(context):
            return None
        command = self._command.Eval(context)
        return pushed_body(self._model, command.link) if isinstance(command, PushCommand) else None

    def _update(self, context, state) -> EventStatus:
        s = self.get_state(context)
        new = self._next_state(s, context)
        if new is not s:
            state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()

    def _next_state(self, s: _State, context) -> _State:
        t = context.get_time()
        try:
            phase = Phase(int(round(float(self._phase.Eval(context)[0]))))
        except ValueError:  # not a controller phase (a miswired input): nothing to act on
            return s
        if s.window == "idle":
            if phase not in _ACTIVE:
                return s
            window = "approach" if phase == Phase.APPROACH else "push"
            return dataclasses.replace(
                s,
                window=window,
                count=s.count + 1,
                t_window=t,
                approach=None,
                pushed=self._pushed(context),
            )
        if s.window == "approach" and phase in (Phase.PUSH, Phase.RETRACT):
            tracks = self._read_tracks(context)
            return dataclasses.replace(s, window="push", t_window=t, approach=tracks)
        if phase == Phase.REJECTED:
            return self._finish(s, t, "rejected", "the controller refused the command")
        if phase != Phase.DONE:
            return s
        tracks = self._read_tracks(context)
        approach = s.approach
        if tracks is None:
            return self._finish(s, t, "failed", "no feature tracks on the tracks input")
        if s.window == "approach" or tracks.num_frames == 0 or tracks.t[0] < s.t_window - 1e-9:
            # The tracker did not restart for the push window (the push phase was shorter
            # than its frame period, or it never came): these tracks span the interaction.
            approach = None
        if tracks.num_frames < 2 or tracks.num_features == 0:
            return self._finish(s, t, "failed", "fewer than two frames or no features tracked")
        view = self._view.Eval(context) if self._view.HasValue(context) else None
        if not isinstance(view, CameraView):
            view = None
        try:
            q, details, _ = observe_interaction(
                self._model,
                s.q,
                approach,
                tracks,
                self._config,
                pushed=s.pushed,
                final_view=view,
            )
        except ValueError as e:  # tracks without depth or camera pose
            return self._finish(s, t, "failed", str(e))
        seen = sorted(n for n, d in details.items() if d.get("observed"))
        message = f"observed {', '.join(seen)}" if seen else "no joint or body was observed"
        return self._finish(
            s, t, "observed", message, q=q, details=details, num_features=tracks.num_features
        )

    def _finish(self, s: _State, t, status, message, *, q=None, details=None, num_features=0):
        q_after = dict(s.q) if q is None else dict(q)
        observation = ConfigurationObservation(
            interaction=s.count,
            status=status,
            message=message,
            t=float(t),
            q_before=dict(s.q),
            q_after=q_after,
            details=dict(details or {}),
            pushed=s.pushed,
            num_features=int(num_features),
        )
        points = s.points if q is None else self._points(q_after)
        return _State(
            window="idle",
            count=s.count,
            t_window=float(t),
            approach=None,
            pushed=None,
            q=q_after,
            points=points,
            observation=observation,
        )
