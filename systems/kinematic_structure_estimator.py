"""A LeafSystem shell around :func:`perception.kinematics.update_kinematic_model` (factor 3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from perception.evidence import BodyMotions, KinematicModel
from perception.kinematics import KinematicsConfig, merge_kinematic_models
from perception.kinematics import estimate_kinematic_structure as _estimate

__all__ = ["KinematicStructureEstimator"]

_NO_MODEL = KinematicModel(bodies=(), joints=(), ok=False, message="no body motions yet")


@dataclass(frozen=True)
class _State:
    """The estimator's abstract state (replaced, never mutated).

    Fields:
        model: the model output now (accumulated over interactions).
        before: the accumulated model before the current interaction (None: none yet).
        key: identifies the last BodyMotions processed (start time, frames, last time).
        interactions: how many interactions contributed.
    """

    model: KinematicModel
    before: KinematicModel | None
    key: tuple | None
    interactions: int


def _key(motions: BodyMotions) -> tuple | None:
    if not motions.bodies or motions.t.shape[0] == 0:
        return None
    return (float(motions.t[0]), int(motions.t.shape[0]), float(motions.t[-1]), len(motions.bodies))


class KinematicStructureEstimator(LeafSystem):
    """Estimates the kinematic structure of the perceived bodies, over interactions.

    .. pydrake_system::

        name: KinematicStructureEstimator
        input_ports:
        - body_motions
        output_ports:
        - kinematic_model

    Ports:
        body_motions: abstract ``BodyMotions`` of the current interaction (the bodies'
            shape and motion, e.g. from ``ShapeMotionEstimator``).
        kinematic_model: abstract ``KinematicModel``, accumulated over all interactions so
            far; ``ok=False`` with a message until there is enough evidence.

    State: one abstract value holding the accumulated model. A periodic unrestricted update
    (every ``period`` seconds) looks at the input; when a *new* ``BodyMotions`` has arrived
    (a different start time, frame count or end time), it estimates its structure, testing
    the model so far's joints against it (``previous`` of
    :func:`perception.kinematics.analyze_kinematic_structure`), and accumulates it
    (:func:`perception.kinematics.merge_kinematic_models`). A ``BodyMotions``
    with the same start time as the last one is the same interaction with more frames: it
    replaces that interaction's contribution instead of being counted twice. Too little
    evidence is reported on the output, never raised.

    Args:
        period: seconds between checks of the input (> 0).
        config: the structure-estimation parameters.

    Raises:
        ValueError: for a non-positive period or a config of the wrong type.
    """

    def __init__(
        self,
        *,
        period: float = 0.1,
        config: KinematicsConfig = KinematicsConfig(),  # noqa: B008 (frozen dataclass)
    ):
        super().__init__()
        if not np.isfinite(period) or period <= 0:
            raise ValueError(f"period: expected a positive time in s, got {period}")
        if not isinstance(config, KinematicsConfig):
            raise ValueError(f"config: expected a KinematicsConfig, got {type(config).__name__}")
        self._config = config
        self._input = self.DeclareAbstractInputPort(
            "body_motions",
            AbstractValue.Make(BodyMotions(bodies=(), t=np.zeros(0), mode="rgbd")),
        )
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(_State(model=_NO_MODEL, before=None, key=None, interactions=0))
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self._output = self.DeclareAbstractOutputPort(
            "kinematic_model",
            lambda: AbstractValue.Make(_NO_MODEL),
            self._calc,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )

    def _update(self, context, state) -> None:
        if not self._input.HasValue(context):
            return
        motions = self._input.Eval(context)
        if not isinstance(motions, BodyMotions):
            return
        key = _key(motions)
        current: _State = context.get_abstract_state(self._state).get_value()
        if key is None or key == current.key:
            return
        same_interaction = current.key is not None and key[0] == current.key[0]
        before = current.before if same_interaction else current.model
        interactions = current.interactions + (0 if same_interaction else 1)
        try:
            new = _estimate(motions, config=self._config, previous=before)
        except ValueError as e:  # malformed evidence: a state, not a crash
            new = KinematicModel(bodies=(), joints=(), ok=False, message=f"bad evidence: {e}")
        if before is None or not before.ok:
            model = new
        else:
            try:
                model = merge_kinematic_models(
                    before,
                    new,
                    consistency_angle_deg=self._config.consistency_angle_deg,
                    consistency_offset_m=self._config.consistency_offset_m,
                )
            except ValueError as e:
                model = KinematicModel(
                    bodies=before.bodies,
                    joints=before.joints,
                    root=before.root,
                    frame=before.frame,
                    scale_known=before.scale_known,
                    ok=before.ok,
                    message=f"latest evidence not merged: {e}",
                )
        state.get_mutable_abstract_state(self._state).set_value(
            _State(model=model, before=before, key=key, interactions=interactions)
        )

    def _calc(self, context, output) -> None:
        output.set_value(context.get_abstract_state(self._state).get_value().model)

    def num_interactions(self, context) -> int:
        """How many interactions (distinct ``BodyMotions`` start times) were accumulated."""
        return context.get_abstract_state(self._state).get_value().interactions
