"""Trials and learning: the relational planner learns which pushes reveal joints."""

import numpy as np
import pytest

from learning.experiments import RandomPolicy, RelationalPolicy, run_experiment, run_trial
from perception.evidence import DiscoveredBody, DiscoveredJoint, KinematicModel


class ToyChain:
    """A chain whose joints show only under the right push.

    Links not yet separated by a revealed joint are perceived as one body. A
    push on a body reveals the first hidden joint inside it that the action
    moves: a revolute joint by pushing across (minor axis), a prismatic joint
    by pushing along (major axis); a diagonal push reveals nothing.
    """

    def __init__(self, spec):
        self.spec = spec
        self.revealed = set()

    def _model(self):
        groups, current = [], [0]
        for k in range(len(self.spec)):
            if k in self.revealed:
                groups.append(current)
                current = []
            current.append(k + 1)
        groups.append(current)
        bodies = []
        for g, links in enumerate(groups):
            pts = np.array([[0.1 * i, 0.0, 0.0] for i in links] + [[0.1 * links[0], 0.02, 0.0]])
            bodies.append(DiscoveredBody(id=g, points=pts, feature_ids=np.full(len(pts), -1)))
        self.group_links = groups
        joints = []
        for g in range(len(groups) - 1):
            k = groups[g][-1]  # joint k joins links k and k+1
            kind = "revolute" if self.spec[k] == "R" else "prismatic"
            conf = [0, 0, 1, 0] if kind == "revolute" else [0, 1, 0, 0]
            joints.append(
                DiscoveredJoint(
                    parent=g,
                    child=g + 1,
                    type=kind,
                    confidences=conf,
                    axis=[0, 0, 1],
                    point=[0, 0, 0],
                )
            )
        return KinematicModel(bodies=tuple(bodies), joints=tuple(joints))

    def reset(self, rng):
        self.revealed = set()
        return self._model()

    def push(self, model, link, action):
        links = self.group_links[link]
        for k in range(links[0], links[-1]):  # joints inside the body
            wanted = "minor" if self.spec[k] == "R" else "major"
            if k not in self.revealed and wanted in action:
                self.revealed.add(k)
                break
        return self._model()

    def solved(self, model):
        return len(self.revealed) == len(self.spec)


def test_trial_records_rewards_and_states():
    env = ToyChain("RP")
    result = run_trial(env, RandomPolicy(), np.random.default_rng(0), max_pushes=200)
    assert result.solved
    assert result.pushes == len(result.rewards) == len(result.states) - 1
    # Each joint found adds a link, the joint and at least the new link's property;
    # pushes that reveal nothing earn nothing.
    positive = [r for r in result.rewards if r > 0]
    assert len(positive) == 2 and min(positive) >= 3
    assert result.states[-1].startswith(("R(", "P("))
    with pytest.raises(ValueError, match="max_pushes"):
        run_trial(env, RandomPolicy(), np.random.default_rng(0), max_pushes=0)


def test_learned_policy_needs_fewer_pushes_than_random():
    spec = "RPRPR"
    learned = run_experiment(
        ToyChain(spec), RelationalPolicy(), np.random.default_rng(1), trials=30, max_pushes=200
    )
    random = run_experiment(
        ToyChain(spec), RandomPolicy(), np.random.default_rng(1), trials=30, max_pushes=200
    )
    assert all(r.solved for r in learned + random)
    late_learned = np.mean([r.pushes for r in learned[-10:]])
    late_random = np.mean([r.pushes for r in random[-10:]])
    assert late_learned < 0.7 * late_random
    with pytest.raises(ValueError, match="trials"):
        run_experiment(ToyChain(spec), RandomPolicy(), np.random.default_rng(0), trials=0)
