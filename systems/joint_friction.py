"""Dry friction that sticks, for joints of a MultibodyPlant.

Drake 1.51's joints have viscous damping only, so an object that holds its pose
by friction in its joints (a laptop screen held half open, a stiff hinge) falls
to its stops in simulation. A regularized Coulomb law ``-tau_max tanh(v / v_s)``
cannot hold either: against a steady load it creeps at a speed set by ``v_s``.
:class:`JointStiction` is the elasto-plastic friction model instead (a stiff
spring-damper to an anchor that slides once the friction limit is reached, as in
Dahl's and the LuGre models): a joint sticks under any load below its friction
limit, with a deflection of a fraction of a degree, and slides with the Coulomb
torque above it. No library offers this as a Drake system; it is a handful of
lines per step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

__all__ = ["JointStiction", "StictionJoint", "stiction_gains"]

#: How far a sticking joint deflects at its friction limit: rad (revolute) or m
#: (prismatic). Small against what perception or a target tolerance resolves
#: (0.2 deg, 0.5 mm), large enough for a spring that an explicit 2 ms step keeps stable.
STICK_DEFLECTION = {"revolute": math.radians(0.2), "prismatic": 0.0005}


@dataclass(frozen=True, kw_only=True)
class StictionJoint:
    """One joint's friction, in the plant's state and velocity vectors.

    Attributes:
        position_index: the joint coordinate's index in q.
        velocity_index: its index in v.
        tau_max: the friction limit, N m (revolute) or N (prismatic), > 0.
        stiffness: the sticking spring, N m/rad or N/m, > 0.
        damping: the sticking damper, N m s/rad or N s/m, >= 0.
    """

    position_index: int
    velocity_index: int
    tau_max: float
    stiffness: float
    damping: float

    def __post_init__(self):
        for name in ("tau_max", "stiffness"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive finite value, got {value!r}")
        if not (math.isfinite(self.damping) and self.damping >= 0):
            raise ValueError(f"damping: expected a finite value >= 0, got {self.damping!r}")
        if self.position_index < 0 or self.velocity_index < 0:
            raise ValueError(
                "position_index, velocity_index: expected indices >= 0, got "
                f"{self.position_index}, {self.velocity_index}"
            )


def stiction_gains(
    *, tau_max: float, inertia: float, period: float, deflection: float
) -> tuple[float, float]:
    """The sticking spring and damper for one joint, stable under an explicit step.

    The spring is ``tau_max / deflection`` (the joint deflects ``deflection`` at its
    friction limit), softened where needed so that its natural frequency times the
    step stays at most 0.3; the damper gives a damping ratio of 0.7, capped so that
    ``damping * period / inertia <= 0.5`` (the torque is computed from the state at
    the start of each plant step).

    Args:
        tau_max: the friction limit, N m or N (> 0).
        inertia: the joint's effective inertia (the mass matrix's diagonal entry),
            kg m^2 or kg (> 0).
        period: the plant's step, s (> 0).
        deflection: rad or m (> 0).

    Returns:
        (stiffness, damping).
    """
    for name, value in (
        ("tau_max", tau_max),
        ("inertia", inertia),
        ("period", period),
        ("deflection", deflection),
    ):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name}: expected a positive finite value, got {value!r}")
    stiffness = min(tau_max / deflection, inertia * (0.3 / period) ** 2)
    damping = min(2.0 * 0.7 * math.sqrt(stiffness * inertia), 0.5 * inertia / period)
    return stiffness, damping


class JointStiction(LeafSystem):
    """Elasto-plastic dry friction on chosen joints (see the module docstring).

    Each joint ``i`` has an anchor ``a_i`` (discrete state, set to the joint's
    position when the simulation initializes). The generalized force is
    ``clip(-k_i z_i - c_i v_i, -tau_max_i, tau_max_i)`` with the deflection
    ``z_i = clip(q_i - a_i, -tau_max_i / k_i, tau_max_i / k_i)``; after every
    step the anchor is dragged so that ``|q_i - a_i| <= tau_max_i / k_i`` (the
    joint slid). Other velocities get zero.

    Input ``state``: the plant's (q, v). Output ``generalized_force``: one value
    per plant velocity, for the plant's ``applied_generalized_force`` input (a
    force, not a constraint, so the plant's own contact and limits stay in charge).
    """

    def __init__(
        self,
        *,
        num_positions: int,
        num_velocities: int,
        joints: Sequence[StictionJoint],
        period: float,
    ):
        """Args:
        num_positions, num_velocities: the plant's state sizes.
        joints: the joints with friction (at least one, distinct).
        period: the anchor update period, s: the plant's step.
        """
        super().__init__()
        joints = list(joints)
        if not joints:
            raise ValueError("joints: expected at least one StictionJoint, got none")
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period: expected a positive step in seconds, got {period!r}")
        qi = np.array([j.position_index for j in joints])
        vi = np.array([j.velocity_index for j in joints])
        if qi.max() >= num_positions or vi.max() >= num_velocities:
            raise ValueError(
                f"joints: indices beyond the plant's {num_positions} positions or "
                f"{num_velocities} velocities"
            )
        if len(set(vi.tolist())) != len(vi):
            raise ValueError(f"joints: one velocity index given twice in {vi.tolist()}")
        self._nq, self._nv = int(num_positions), int(num_velocities)
        self._qi, self._vi = qi, vi
        self._tau = np.array([j.tau_max for j in joints])
        self._k = np.array([j.stiffness for j in joints])
        self._c = np.array([j.damping for j in joints])
        self._z_max = self._tau / self._k
        self._state = self.DeclareVectorInputPort("state", self._nq + self._nv)
        self._anchor = self.DeclareDiscreteState(len(joints))
        self.DeclareVectorOutputPort("generalized_force", self._nv, self._calc_force)
        self.DeclareInitializationDiscreteUpdateEvent(self._reset_anchor)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._drag_anchor)

    def _qv(self, context) -> tuple[np.ndarray, np.ndarray]:
        x = self._state.Eval(context)
        return x[self._qi], x[self._nq + self._vi]

    def _reset_anchor(self, context, discrete_state) -> None:
        q, _ = self._qv(context)
        discrete_state.set_value(self._anchor, q)

    def _drag_anchor(self, context, discrete_state) -> None:
        q, _ = self._qv(context)
        a = context.get_discrete_state(self._anchor).get_value()
        discrete_state.set_value(self._anchor, q - np.clip(q - a, -self._z_max, self._z_max))

    def _calc_force(self, context, output: BasicVector) -> None:
        q, v = self._qv(context)
        a = context.get_discrete_state(self._anchor).get_value()
        z = np.clip(q - a, -self._z_max, self._z_max)
        tau = np.zeros(self._nv)
        tau[self._vi] = np.clip(-self._k * z - self._c * v, -self._tau, self._tau)
        output.SetFromVector(tau)
