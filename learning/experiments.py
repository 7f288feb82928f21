"""Trials and learning curves: a policy pushes until the perceived structure is right.

A *trial* (thesis 11.4.1) starts an object at a random configuration; in each
step the policy picks a link and one of the six actions from the relational
state, the environment executes the push and re-perceives the object, and the
policy learns from the reward (links, link properties and joints newly
discovered). The trial ends when an external observer says the perceived
structure is the true one, or at a step cap. An *experiment* is a sequence of
trials with one policy whose experience carries over from trial to trial.

Beyond the thesis, delayed reward: a :class:`RelationalPolicy` with a discount
> 0 and the joint-configuration edge attribute
(:func:`learning.relational_state.joint_displacement_level`) is the multi-step
planner; it learns a push that is worth nothing by itself but opens the way to
a later discovery (a bolt slid before a door swings). The push that ends a
trial is learned with no future value.

The environment is anything with the :class:`Environment` methods: the fast
planar world (``diagrams.planar_learning``) or the full diagram with the arm
and the camera.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from learning.qfunction import InstanceQFunction, QConfig
from learning.relational_state import ACTIONS, RelationalState, discovery_reward, state_from_model
from perception.evidence import DiscoveredJoint, KinematicModel

__all__ = [
    "Environment",
    "Policy",
    "RandomPolicy",
    "RelationalPolicy",
    "TrialResult",
    "run_experiment",
    "run_trial",
]


class Environment(Protocol):
    """What a trial needs of the world."""

    def reset(self, rng: np.random.Generator) -> KinematicModel:
        """Starts a new trial (random configuration); returns the first perceived model."""

    def push(self, model: KinematicModel, link: int, action: str) -> KinematicModel:
        """Executes ``action`` on perceived ``link`` of ``model``; returns the new model."""

    def solved(self, model: KinematicModel) -> bool:
        """The external observer: is the perceived structure the true one?"""


class Policy(Protocol):
    """Chooses pushes from relational states and learns from their rewards.

    ``learn`` gets ``next_state=None`` after the push that ended the trial.
    """

    def choose(self, state: RelationalState, rng: np.random.Generator) -> tuple[int, str]: ...

    def learn(
        self, state: RelationalState, link: int, action: str, reward: float, next_state
    ) -> None: ...


def _movable_links(state: RelationalState, include_background: bool = False) -> list[int]:
    if include_background:
        return list(state.links)
    links = [n for n in state.links if n != state.background]
    return links or list(state.links)


@dataclass
class RandomPolicy:
    """The baseline: a link and an action uniformly at random; learns nothing.

    Attributes:
        include_background: also push the background link (where links not yet
            separated from a fixed base hide; the thesis pushes only the others).
    """

    include_background: bool = False

    def choose(self, state: RelationalState, rng: np.random.Generator) -> tuple[int, str]:
        links = _movable_links(state, self.include_background)
        if not links:
            raise ValueError("state: no link to act on (the model has no link)")
        return int(links[int(rng.integers(len(links)))]), ACTIONS[int(rng.integers(len(ACTIONS)))]

    def learn(self, state, link, action, reward, next_state) -> None:
        return None


@dataclass
class RelationalPolicy:
    """The thesis's planner: instance-based Q-learning over relational states.

    Attributes:
        q: the Q table (its ``config.discount`` > 0 makes it a multi-step planner).
        include_background: also push the background link (see :class:`RandomPolicy`).
        joint_configuration: None for the thesis's relational state, or a
            function of a perceived joint giving the edges' configuration
            attribute (e.g. :func:`learning.relational_state.joint_displacement_level`):
            the state the policy chooses and learns in; :func:`run_trial` uses
            :meth:`state` for it.
    """

    q: InstanceQFunction = field(default_factory=InstanceQFunction)
    include_background: bool = False
    joint_configuration: Callable[[DiscoveredJoint], str] | None = None

    @classmethod
    def with_config(
        cls,
        config: QConfig,
        *,
        include_background: bool = False,
        joint_configuration: Callable[[DiscoveredJoint], str] | None = None,
    ) -> RelationalPolicy:
        return cls(
            q=InstanceQFunction(config=config),
            include_background=include_background,
            joint_configuration=joint_configuration,
        )

    def state(self, model: KinematicModel) -> RelationalState:
        """The relational state this policy sees of ``model``."""
        return state_from_model(model, joint_configuration=self.joint_configuration)

    def choose(self, state: RelationalState, rng: np.random.Generator) -> tuple[int, str]:
        links = _movable_links(state, self.include_background)
        link, action, _ = self.q.choose(state, rng, links=links)
        return link, action

    def learn(self, state, link, action, reward, next_state) -> None:
        self.q.update(state, link, action, reward, next_state)


@dataclass(frozen=True)
class TrialResult:
    """One trial.

    Attributes:
        pushes: pushes used (the step cap if not solved).
        solved: whether the true structure was perceived.
        rewards: reward of every push.
        states: the perceived relational state after every push, in the
            thesis's notation (the first entry is before any push).
        wall_time: seconds.
    """

    pushes: int
    solved: bool
    rewards: tuple[float, ...]
    states: tuple[str, ...]
    wall_time: float


def run_trial(
    env: Environment,
    policy: Policy,
    rng: np.random.Generator,
    *,
    max_pushes: int = 40,
    learn: bool = True,
) -> TrialResult:
    """Runs one trial.

    Raises:
        ValueError: if ``max_pushes`` is not positive.
    """
    if max_pushes <= 0:
        raise ValueError(f"max_pushes: expected a positive count, got {max_pushes}")
    start = time.perf_counter()
    model = env.reset(rng)
    if not model.ok or not model.bodies:
        raise ValueError(f"env: the first perceived model is empty ({model.message})")
    # A policy may see a richer state (the joint configuration attribute); the
    # reward counts discoveries only, so it is the same in either state.
    perceive = getattr(policy, "state", state_from_model)
    state = perceive(model)
    rewards, states = [], [state.notation()]
    pushes = 0
    solved = env.solved(model)
    while not solved and pushes < max_pushes:
        link, action = policy.choose(state, rng)
        new_model = env.push(model, link, action)
        pushes += 1
        if new_model.ok and new_model.bodies:
            model = new_model
            next_state = perceive(model)
        else:  # Too little evidence this time: nothing new was learned.
            next_state = state
        reward = float(discovery_reward(state, next_state))
        solved = env.solved(model)
        if learn:
            # The trial ends when the structure is found: nothing follows that state.
            policy.learn(state, link, action, reward, None if solved else next_state)
        rewards.append(reward)
        states.append(next_state.notation())
        state = next_state
    return TrialResult(
        pushes=pushes,
        solved=solved,
        rewards=tuple(rewards),
        states=tuple(states),
        wall_time=time.perf_counter() - start,
    )


def run_experiment(
    env: Environment,
    policy: Policy,
    rng: np.random.Generator,
    *,
    trials: int,
    max_pushes: int = 40,
) -> list[TrialResult]:
    """Runs ``trials`` trials in a row with one policy (its experience carries over).

    Raises:
        ValueError: if ``trials`` is not positive.
    """
    if trials <= 0:
        raise ValueError(f"trials: expected a positive count, got {trials}")
    return [run_trial(env, policy, rng, max_pushes=max_pushes) for _ in range(trials)]
