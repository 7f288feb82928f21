"""The learned relational planner in the planner slot (thesis chapter 11).

:class:`RelationalPlanner` is a :class:`~systems.planners.PlannerSystem` whose
policy is :class:`RelationalPolicy`: at each interaction it abstracts the
model to its relational state, rewards the previous push with what it revealed
(links, link properties and joints newly discovered), updates the
instance-based Q-function, and chooses the next (link, action) by exploration
or Interval Estimation. The maths is in :mod:`learning`; this is the shell.

The policy is idempotent per interaction: the slot's output is pulled once per
interaction, and a repeated evaluation for the same interaction index returns
the same command without learning twice.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from learning.qfunction import InstanceQFunction
from learning.relational_state import (
    RelationalState,
    discovery_reward,
    link_size,
    state_from_model,
)
from perception.evidence import DiscoveredBody, KinematicModel, PushCommand
from planning.push_primitives import PushPrimitiveConfig, push_primitive
from systems.planners import PlannerSystem, candidate_links

__all__ = ["RelationalPlanner", "RelationalPlannerConfig", "RelationalPolicy"]


@dataclass(frozen=True, kw_only=True)
class RelationalPlannerConfig:
    """Parameters of the learned planner.

    Fields:
        seed: seed of exploration and ties.
        min_link_points: links with fewer world points are not pushed.
        primitives: the push-primitive parameters.
    """

    seed: int = 0
    min_link_points: int = 6
    primitives: PushPrimitiveConfig = field(default_factory=PushPrimitiveConfig)

    def __post_init__(self):
        if int(self.seed) < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {self.seed}")
        if int(self.min_link_points) < 3:
            raise ValueError(f"min_link_points: expected >= 3, got {self.min_link_points}")


def _state(model: KinematicModel, link_points_W: Mapping[int, np.ndarray]) -> RelationalState:
    """The relational state; before any model, the pushed object as one link."""
    if model.ok and model.bodies:
        return state_from_model(model)
    links = {}
    for i, p in link_points_W.items():
        p = np.asarray(p, dtype=float)
        p = p[np.isfinite(p).all(axis=1)]
        body = DiscoveredBody(id=int(i), points=p, feature_ids=np.full(len(p), -1))
        links[int(i)] = {"size": link_size(body)}
    return RelationalState.from_edges(links, [])


class RelationalPolicy:
    """The learned policy: ``policy(model, link_points_W, interaction) -> PushCommand | None``.

    Args:
        q: the experience (a fresh table by default; load one to transfer).
        config: the parameters.
    """

    def __init__(
        self, q: InstanceQFunction | None = None, *, config: RelationalPlannerConfig | None = None
    ):
        self.q = q if q is not None else InstanceQFunction()
        self.config = config or RelationalPlannerConfig()
        self._rng = np.random.default_rng(int(self.config.seed))
        self._last: tuple[RelationalState, int, str] | None = None
        self._decided: dict[int, PushCommand | None] = {}
        self.rewards: list[float] = []

    def __call__(
        self, model: KinematicModel, link_points_W: Mapping[int, np.ndarray], interaction: int
    ) -> PushCommand | None:
        interaction = int(interaction)
        if interaction < 0:
            raise ValueError(f"interaction: expected >= 0, got {interaction}")
        if interaction in self._decided:
            return self._decided[interaction]
        links = candidate_links(
            model, link_points_W, min_points=self.config.min_link_points, movable_only=True
        )
        state = _state(model, link_points_W)
        if self._last is not None:
            before, link, action = self._last
            reward = float(discovery_reward(before, state))
            self.q.update(before, link, action, reward, state)
            self.rewards.append(reward)
            self._last = None
        # Links of the state with points to push (a contracted link pushes on its points).
        pushable = [n for n in state.links if n in links]
        if not pushable:
            self._decided[interaction] = None
            return None
        link, action, _ = self.q.choose(state, self._rng, links=pushable)
        points = np.asarray(link_points_W[link], dtype=float)
        points = points[np.isfinite(points).all(axis=1)]
        command = push_primitive(points, action, link=link, config=self.config.primitives)
        self._last = (state, link, action)
        self._decided[interaction] = command
        return command


class RelationalPlanner(PlannerSystem):
    """The learned relational planner: ports as :class:`~systems.planners.PlannerSystem`.

    Args:
        q: prior experience (e.g. ``InstanceQFunction.load(path)``), or None.
        config: the parameters.

    Attributes:
        policy: the :class:`RelationalPolicy` (its ``q`` is the experience to save).
    """

    def __init__(
        self, *, q: InstanceQFunction | None = None, config: RelationalPlannerConfig | None = None
    ):
        self.policy = RelationalPolicy(q, config=config)
        super().__init__(self.policy)
