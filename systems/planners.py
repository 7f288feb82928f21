"""The planner slot of the interactive-perception diagram, and its baseline planner.

A planner chooses the next push from what perception found so far. Every planner in the
slot is a :class:`PlannerSystem`: a ``LeafSystem`` with the same three input ports and one
output port, built around a *policy* callable, so that the learned relational planner and
the model-predictive planner plug in by passing their own policy (or subclassing and
passing it to ``super().__init__``):

``policy(model, link_points_W, interaction) -> PushCommand | None``

* ``model``: the accumulated :class:`~perception.evidence.KinematicModel` (``ok=False``
  before the first analysis);
* ``link_points_W``: ``{body id: (N, 3) points}``, the links' points in the world frame
  in their *current* configuration, metres (from depth, or from the table plane in
  monocular mode); before any segmentation, one entry for the whole object;
* ``interaction``: the index of the interaction to plan (0, 1, ...).

A policy returns None when it has nothing to push (no link with enough points).

The baseline :class:`RandomPlanner` picks uniformly among the six primitives of
:mod:`planning.push_primitives` on the links found so far (the static body's part on the
object included: what no push has moved yet is in it). It draws from a generator seeded
with ``(seed, interaction)``, so the same inputs always give the same command and a run is
reproducible.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from perception.evidence import KinematicModel, PushCommand
from planning.push_primitives import ACTIONS, PushPrimitiveConfig, push_primitive

__all__ = [
    "Policy",
    "PlannerSystem",
    "RandomPlanner",
    "RandomPlannerConfig",
    "candidate_links",
    "random_push",
]

#: A planner's decision rule (see the module docstring).
Policy = Callable[[KinematicModel, Mapping[int, np.ndarray], int], PushCommand | None]

_NO_MODEL = KinematicModel(bodies=(), joints=(), ok=False, message="no model yet")


class PlannerSystem(LeafSystem):
    """A planner in the slot: the common ports around a policy.

    .. pydrake_system::

        name: PlannerSystem
        input_ports:
        - kinematic_model
        - link_points_W
        - interaction
        output_ports:
        - command

    Ports:
        kinematic_model: abstract ``KinematicModel``, the model so far.
        link_points_W: abstract ``dict[int, numpy.ndarray]``, body id -> (N, 3) world
            points of that link now, metres.
        interaction: abstract ``int``, the index of the interaction to plan.
        command: abstract ``PushCommand`` or None (nothing to push); computed on demand
            and cached until an input changes, so the diagram pulls it once per
            interaction.

    A policy that raises ``ValueError`` (e.g. a link whose points are degenerate) gives
    None on the output: too little evidence is a state. ``last_message`` keeps why.

    Args:
        policy: the decision rule.

    Raises:
        ValueError: if ``policy`` is not callable.
    """

    def __init__(self, policy: Policy):
        super().__init__()
        if not callable(policy):
            raise ValueError(f"policy: expected a callable, got {type(policy).__name__}")
        self._policy = policy
        self.last_message = ""
        self._model = self.DeclareAbstractInputPort(
            "kinematic_model", AbstractValue.Make(_NO_MODEL)
        )
        self._links = self.DeclareAbstractInputPort("link_points_W", AbstractValue.Make({}))
        self._interaction = self.DeclareAbstractInputPort("interaction", AbstractValue.Make(0))
        tickets = {
            self.input_port_ticket(p.get_index())
            for p in (self._model, self._links, self._interaction)
        }
        self.DeclareAbstractOutputPort(
            "command",
            lambda: AbstractValue.Make(None),
            self._calc,
            prerequisites_of_calc=tickets,
        )

    def _calc(self, context, output) -> None:
        model = self._model.Eval(context) if self._model.HasValue(context) else _NO_MODEL
        links = self._links.Eval(context) if self._links.HasValue(context) else {}
        k = int(self._interaction.Eval(context)) if self._interaction.HasValue(context) else 0
        if not isinstance(model, KinematicModel):
            model = _NO_MODEL
        try:
            command = self._policy(model, dict(links), k)
            self.last_message = "" if command is not None else "no link to push"
        except ValueError as e:
            command = None
            self.last_message = f"no push planned: {e}"
        output.set_value(command)


@dataclass(frozen=True, kw_only=True)
class RandomPlannerConfig:
    """Parameters of the baseline planner.

    Fields:
        seed: seed of the choices (combined with the interaction index).
        min_link_points: links with fewer world points are not pushed.
        movable_only: once the model has a movable body, push only movable bodies.
            Off by default: the static body's part on the object (above the table) is a
            link found so far too, and it holds what no push has moved yet (the second
            drawer of a cabinet, the other elevator door): pushing only the bodies seen
            moving would never find those joints.
        primitives: the push-primitive parameters (distance, force cap, ...).
    """

    seed: int = 0
    min_link_points: int = 6
    movable_only: bool = False
    primitives: PushPrimitiveConfig = PushPrimitiveConfig()

    def __post_init__(self):
        if int(self.seed) < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {self.seed}")
        if int(self.min_link_points) < 3:
            raise ValueError(f"min_link_points: expected >= 3, got {self.min_link_points}")
        if not isinstance(self.primitives, PushPrimitiveConfig):
            raise ValueError(
                f"primitives: expected a PushPrimitiveConfig, got {type(self.primitives).__name__}"
            )


def candidate_links(
    model: KinematicModel,
    link_points_W: Mapping[int, np.ndarray],
    *,
    min_points: int = 6,
    movable_only: bool = True,
) -> list[int]:
    """The link ids a planner may push, sorted.

    Args:
        model: the model so far.
        link_points_W: body id -> (N, 3) world points.
        min_points: links with fewer points are left out.
        movable_only: leave out bodies the model knows as static, when it has any
            non-static body.

    Returns:
        The ids (possibly empty).
    """
    ids = [
        int(i)
        for i, p in link_points_W.items()
        if np.asarray(p).ndim == 2
        and np.isfinite(np.asarray(p, float)).all(axis=1).sum() >= min_points
    ]
    if movable_only and model.ok:
        static = {b.id for b in model.bodies if b.static}
        moving = [i for i in ids if i not in static]
        if moving:
            ids = moving
    return sorted(ids)


def random_push(
    model: KinematicModel,
    link_points_W: Mapping[int, np.ndarray],
    interaction: int,
    *,
    config: RandomPlannerConfig | None = None,
) -> PushCommand | None:
    """The baseline policy: a uniform (link, primitive) pair, seeded.

    The other links' points are obstacles for a pull's hook
    (:func:`planning.push_primitives.find_hook`).

    Args:
        model: the model so far.
        link_points_W: body id -> (N, 3) world points of each link now, m.
        interaction: the interaction index (part of the seed).
        config: the parameters.

    Returns:
        The command, or None when no link has enough points.

    Raises:
        ValueError: from :func:`planning.push_primitives.push_primitive` for degenerate
            points, or a negative ``interaction``.
    """
    config = config or RandomPlannerConfig()
    if int(interaction) < 0:
        raise ValueError(f"interaction: expected >= 0, got {interaction}")
    links = candidate_links(
        model, link_points_W, min_points=config.min_link_points, movable_only=config.movable_only
    )
    if not links:
        return None
    rng = np.random.default_rng([int(config.seed), int(interaction)])
    link = links[int(rng.integers(len(links)))]
    action = ACTIONS[int(rng.integers(len(ACTIONS)))]
    points = np.asarray(link_points_W[link], dtype=float)
    points = points[np.isfinite(points).all(axis=1)]
    # The other links are obstacles for a pull's hook (an open drawer above a handle).
    others = [
        q
        for i, p in link_points_W.items()
        if i != link and (q := np.asarray(p, dtype=float)).ndim == 2 and q.shape[1] == 3
    ]
    obstacles = np.vstack(others) if others else None
    return push_primitive(
        points, action, link=link, obstacles_W=obstacles, config=config.primitives
    )


class RandomPlanner(PlannerSystem):
    """The baseline planner: uniform among the six primitives on the links found so far.

    Ports as :class:`PlannerSystem`; the policy is :func:`random_push`.

    Args:
        config: the parameters (seed, primitive distance and force).

    Raises:
        ValueError: for a config of the wrong type.
    """

    def __init__(self, *, config: RandomPlannerConfig | None = None):
        config = config or RandomPlannerConfig()
        if not isinstance(config, RandomPlannerConfig):
            raise ValueError(f"config: expected a RandomPlannerConfig, got {type(config).__name__}")
        self.config = config
        super().__init__(lambda m, p, k: random_push(m, p, k, config=config))
