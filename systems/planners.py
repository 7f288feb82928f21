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

A policy built with ``uses_history=True`` is also given ``history``: the outcomes of the
pushes made so far (:class:`~perception.evidence.PushOutcome`, from the ``push_history``
input port), as a fourth argument.

The baseline :class:`RandomPlanner` picks among the six primitives of
:mod:`planning.push_primitives` on the links found so far (the static body's part on the
object included: what no push has moved yet is in it). Before anything was seen moving the
links are the separate objects seen in depth, and it draws them by size (the square root
of their number of depth points: not the 32-point sliver of a cube's edge as often as the
box beside it); afterwards it draws the links alike (but see below), the primitive uniformly. It
remembers where pushes moved nothing (the ``push_history`` port): a push that ends
against something static (a distractor standing apart, the frame of a cabinet) says that
part does not move, so the same push there is not made again while another is left, and,
until something was seen moving, an object such a push landed on is drawn less often
(``RandomPlannerConfig.still_weight`` per such push; afterwards, when the static body's
part may still hold a closed drawer, gentler: ``segmented_still_weight``). A command the
controller refused (out of reach) counts the same, and a link with no push left that
repeats none of those is not drawn while another link has one. It draws from a generator
seeded with ``(seed, interaction)``, so the same inputs always give the same command and a
run is reproducible.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from scipy.spatial import cKDTree

from perception.evidence import KinematicModel, PushCommand, PushOutcome
from planning.push_primitives import (
    ACTIONS,
    PushPrimitiveConfig,
    push_primitive,
    push_primitives,
)

__all__ = [
    "Policy",
    "PlannerSystem",
    "RandomPlanner",
    "RandomPlannerConfig",
    "candidate_links",
    "random_push",
    "repeats_futile_push",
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
        - push_history
        output_ports:
        - command

    Ports:
        kinematic_model: abstract ``KinematicModel``, the model so far.
        link_points_W: abstract ``dict[int, numpy.ndarray]``, body id -> (N, 3) world
            points of that link now, metres.
        interaction: abstract ``int``, the index of the interaction to plan.
        push_history: abstract ``tuple`` of ``PushOutcome``, the pushes made so far and
            whether each moved anything (default: none); read only by a policy built
            with ``uses_history=True``.
        command: abstract ``PushCommand`` or None (nothing to push); computed on demand
            and cached until an input changes, so the diagram pulls it once per
            interaction.

    A policy that raises ``ValueError`` (e.g. a link whose points are degenerate) gives
    None on the output: too little evidence is a state. ``last_message`` keeps why.

    Args:
        policy: the decision rule.
        uses_history: call ``policy(model, link_points_W, interaction, history)``, with
            the ``push_history`` input's outcomes as a tuple.

    Raises:
        ValueError: if ``policy`` is not callable.
    """

    def __init__(self, policy: Policy, *, uses_history: bool = False):
        super().__init__()
        if not callable(policy):
            raise ValueError(f"policy: expected a callable, got {type(policy).__name__}")
        self._policy = policy
        self._uses_history = bool(uses_history)
        self.last_message = ""
        self._model = self.DeclareAbstractInputPort(
            "kinematic_model", AbstractValue.Make(_NO_MODEL)
        )
        self._links = self.DeclareAbstractInputPort("link_points_W", AbstractValue.Make({}))
        self._interaction = self.DeclareAbstractInputPort("interaction", AbstractValue.Make(0))
        self._history = self.DeclareAbstractInputPort("push_history", AbstractValue.Make(()))
        tickets = {
            self.input_port_ticket(p.get_index())
            for p in (self._model, self._links, self._interaction, self._history)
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
            if self._uses_history:
                history = self._history.Eval(context) if self._history.HasValue(context) else ()
                command = self._policy(model, dict(links), k, tuple(history))
            else:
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
        still_weight: with a history and before anything was seen moving (the links are
            the separate objects seen in depth), a link is drawn with this weight
            (relative to 1) for every push that moved nothing and touched it (its contact
            within ``repeat_radius`` of the link's points): a distractor seen not to move
            under a push is rarely pushed again, but not never. 1: uniform over links.
        segmented_still_weight: the same once the model has a moving body, gentler: the
            static body's link then holds the joints not yet found (a closed drawer), but
            a link that resisted pushes is less likely to move (box_with_flap seed 1: six
            of ten pushes went to two links that never moved). 1: uniform over links.
        size_weighted: before anything was seen moving, draw each object seen in depth
            with a weight proportional to the square root of its number of depth points
            (about its size in the image): a box with a flap rather than the 32-point
            sliver of a picture cube's edge that came apart from the cube in depth, or
            one of three game tokens. False: uniform over the objects.
        repeat_radius: a primitive repeats a push that moved nothing when its contact
            point is within this distance of that push's, m ...
        repeat_min_cos: ... and its direction within ``arccos`` of this of that push's.
            Such primitives are left out while the link has another one.
        primitives: the push-primitive parameters (distance, force cap, ...).
    """

    seed: int = 0
    min_link_points: int = 6
    movable_only: bool = False
    still_weight: float = 0.2
    segmented_still_weight: float = 0.5
    size_weighted: bool = True
    repeat_radius: float = 0.03
    repeat_min_cos: float = 0.5
    primitives: PushPrimitiveConfig = PushPrimitiveConfig()

    def __post_init__(self):
        if int(self.seed) < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {self.seed}")
        if int(self.min_link_points) < 3:
            raise ValueError(f"min_link_points: expected >= 3, got {self.min_link_points}")
        for name in ("still_weight", "segmented_still_weight"):
            v = float(getattr(self, name))
            if not 0 < v <= 1:
                raise ValueError(f"{name}: expected a value in (0, 1], got {v}")
        if not np.isfinite(self.repeat_radius) or float(self.repeat_radius) <= 0:
            raise ValueError(
                f"repeat_radius: expected a positive distance in m, got {self.repeat_radius}"
            )
        if not -1 <= float(self.repeat_min_cos) <= 1:
            raise ValueError(
                f"repeat_min_cos: expected a value in [-1, 1], got {self.repeat_min_cos}"
            )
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


def repeats_futile_push(
    command: PushCommand,
    history,
    *,
    radius: float = 0.03,
    min_cos: float = 0.5,
) -> bool:
    """Whether ``command`` repeats a push of ``history`` that moved nothing: its contact
    point within ``radius`` (m) of that push's and its direction within
    ``arccos(min_cos)`` of that push's."""
    p = np.asarray(command.contact_point_W)
    d = np.asarray(command.direction_W)
    for h in history:
        if h.moved:
            continue
        q = np.asarray(h.command.contact_point_W)
        if np.linalg.norm(p - q) <= radius and float(d @ h.command.direction_W) >= min_cos:
            return True
    return False


def _still_pushes(points: np.ndarray, history, radius: float) -> int:
    """How many pushes of ``history`` that moved nothing touched these link points."""
    contacts = [np.asarray(h.command.contact_point_W) for h in history if not h.moved]
    if not contacts or len(points) == 0:
        return 0
    d, _ = cKDTree(points).query(np.asarray(contacts), k=1)
    return int(np.count_nonzero(d <= radius))


def random_push(
    model: KinematicModel,
    link_points_W: Mapping[int, np.ndarray],
    interaction: int,
    history=(),
    *,
    config: RandomPlannerConfig | None = None,
) -> PushCommand | None:
    """The baseline policy: a seeded random (link, primitive) pair.

    While the model has no moving body (the links are the separate objects seen in
    depth), each link is drawn with weight ``sqrt(m) * config.still_weight ** n``, ``m``
    its number of points (with ``config.size_weighted``) and ``n`` the pushes of
    ``history`` that moved nothing and touched it; afterwards with weight
    ``config.segmented_still_weight ** n``.
    Of the link's six primitives those that repeat a push that moved nothing or that the
    controller refused (:func:`repeats_futile_push`) are left out while another remains;
    then uniform among the rest. A link all of whose primitives repeat such a push is not
    drawn while another link has one left (a cupboard whose far side is out of reach got
    ten refused commands in a row before).

    The other links' points are obstacles for a pull's hook
    (:func:`planning.push_primitives.find_hook`).

    Args:
        model: the model so far.
        link_points_W: body id -> (N, 3) world points of each link now, m.
        interaction: the interaction index (part of the seed).
        history: the :class:`~perception.evidence.PushOutcome` of each push made so far.
        config: the parameters.

    Returns:
        The command, or None when no link has enough points.

    Raises:
        ValueError: from :func:`planning.push_primitives.push_primitive` for degenerate
            points, a negative ``interaction``, or a history entry that is not a
            ``PushOutcome``.
    """
    config = config or RandomPlannerConfig()
    if int(interaction) < 0:
        raise ValueError(f"interaction: expected >= 0, got {interaction}")
    history = tuple(history)
    for i, h in enumerate(history):
        if not isinstance(h, PushOutcome):
            raise ValueError(f"history[{i}]: expected a PushOutcome, got {type(h).__name__}")
    links = candidate_links(
        model, link_points_W, min_points=config.min_link_points, movable_only=config.movable_only
    )
    if not links:
        return None
    rng = np.random.default_rng([int(config.seed), int(interaction)])
    clean = {}
    for i in links:
        p = np.asarray(link_points_W[i], dtype=float)
        clean[i] = p[np.isfinite(p).all(axis=1)]
    # Before anything was seen moving the links are the separate objects seen in depth: a
    # push that moved nothing there found a static object (a distractor). Afterwards the
    # static body's link holds what no push has moved yet (a closed drawer, the other
    # door): a push that moved nothing counts less against its link.
    segmented = model.ok and any(not b.static for b in model.bodies)
    if segmented:
        w = float(config.segmented_still_weight)
        weights = np.array(
            [w ** _still_pushes(clean[i], history, config.repeat_radius) for i in links]
        )
    else:
        weights = np.array(
            [
                float(config.still_weight) ** _still_pushes(clean[i], history, config.repeat_radius)
                * (np.sqrt(len(clean[i])) if config.size_weighted else 1.0)
                for i in links
            ]
        )

    def obstacles_for(link):
        # The other links are obstacles for a pull's hook (an open drawer above a handle).
        others = [
            q
            for i, p in link_points_W.items()
            if i != link and (q := np.asarray(p, dtype=float)).ndim == 2 and q.shape[1] == 3
        ]
        return np.vstack(others) if others else None

    if not any(not h.moved for h in history):
        if np.all(weights == weights[0]):  # uniform: the same draw as with no history
            link = links[int(rng.integers(len(links)))]
        else:
            link = links[int(rng.choice(len(links), p=weights / weights.sum()))]
        action = ACTIONS[int(rng.integers(len(ACTIONS)))]
        return push_primitive(
            clean[link],
            action,
            link=link,
            obstacles_W=obstacles_for(link),
            config=config.primitives,
        )
    # Of each link's primitives, those that repeat a push that moved nothing or was refused
    # are left out; a link with none left is not drawn while another link has some.
    pools, errors = {}, {}
    for i in links:
        try:
            commands = push_primitives(
                clean[i], link=i, obstacles_W=obstacles_for(i), config=config.primitives
            )
        except ValueError as e:  # degenerate points: this link cannot be pushed
            pools[i], errors[i] = ([], []), e
            continue
        fresh = [
            c
            for c in commands
            if not repeats_futile_push(
                c, history, radius=config.repeat_radius, min_cos=config.repeat_min_cos
            )
        ]
        pools[i] = (fresh, commands)
    open_links = np.array([bool(pools[i][0]) for i in links])
    usable = np.array([i not in errors for i in links])
    for keep in (open_links, usable):
        if keep.any() and not keep.all():
            weights = np.where(keep, weights, 0.0)
    if np.all(weights == weights[0]):
        link = links[int(rng.integers(len(links)))]
    else:
        link = links[int(rng.choice(len(links), p=weights / weights.sum()))]
    if link in errors:  # every link's points are degenerate
        raise errors[link]
    fresh, commands = pools[link]
    pool = fresh or commands
    return pool[int(rng.integers(len(pool)))]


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
        super().__init__(
            lambda m, p, k, h: random_push(m, p, k, h, config=config), uses_history=True
        )
