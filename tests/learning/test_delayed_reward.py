"""Delayed reward: the joint-configuration attribute and Q propagation through a latch."""

import json

import numpy as np
import pytest

from learning.experiments import RelationalPolicy, run_experiment
from learning.matching import match_graphs
from learning.qfunction import InstanceQFunction, QConfig
from learning.relational_state import (
    JointConfiguration,
    RelationalState,
    discovery_reward,
    joint_displacement_level,
    state_from_model,
)
from perception.evidence import DiscoveredBody, DiscoveredJoint, KinematicModel


def _body(i, length):
    points = np.zeros((5, 3))
    points[:, 0] = np.linspace(0.0, length, 5)
    points[:, 1] = np.linspace(0.0, 0.01, 5)
    return DiscoveredBody(id=i, points=points, feature_ids=np.arange(5) + 10 * i)


def _joint(a, b, kind, q_last):
    q = np.array([0.0, 0.5 * q_last, q_last])
    return DiscoveredJoint(
        parent=a,
        child=b,
        type=kind,
        confidences=[0, 1, 0, 0] if kind == "prismatic" else [0, 0, 1, 0],
        axis=[1, 0, 0] if kind == "prismatic" else [0, 0, 1],
        point=[np.nan] * 3 if kind == "prismatic" else [0, 0, 0],
        q_range=[min(0.0, q_last), max(0.0, q_last)],
        q=q,
    )


def _bolt_model(q_last):
    return KinematicModel(
        bodies=(_body(0, 0.2), _body(1, 0.04)),
        joints=(_joint(0, 1, "prismatic", q_last),),
        root=0,
    )


def test_joint_displacement_level_bins_the_last_coordinate():
    assert joint_displacement_level(_joint(0, 1, "prismatic", 0.004)) == "c0"
    assert joint_displacement_level(_joint(0, 1, "prismatic", -0.013)) == "c1"  # sign-free
    assert joint_displacement_level(_joint(0, 1, "prismatic", 0.026)) == "c2"
    assert joint_displacement_level(_joint(0, 1, "prismatic", 0.5)) == "c2"  # capped
    assert joint_displacement_level(_joint(0, 1, "revolute", 0.2)) == "c1"  # 0.15 rad bins
    fine = JointConfiguration(prismatic_step=0.005, levels=5)
    assert joint_displacement_level(_joint(0, 1, "prismatic", 0.013), fine) == "c2"
    with pytest.raises(ValueError, match="levels"):
        JointConfiguration(levels=1)
    with pytest.raises(ValueError, match="prismatic_step"):
        JointConfiguration(prismatic_step=0.0)


def test_configuration_attribute_is_off_by_default_and_matched_when_on():
    plain = state_from_model(_bolt_model(0.013))
    assert "config" not in plain.graph.edges[0, 1]
    assert plain.notation() == "P(l_b, L(s, f_1))"
    halfway = state_from_model(_bolt_model(0.013), joint_configuration=joint_displacement_level)
    open_ = state_from_model(_bolt_model(0.026), joint_configuration=joint_displacement_level)
    assert halfway.notation() == "P[c1](l_b, L(s, f_1))"
    assert open_.notation() == "P[c2](l_b, L(s, f_1))"
    names = ("size",)
    # Two configurations of one structure do not unify; one configuration does, exactly.
    assert match_graphs(halfway.graph, open_.graph, names) is None
    same = match_graphs(halfway.graph, halfway.graph, names)
    assert same is not None and same.exact and same.dropped == 0
    # A state without the attribute still unifies with either (the attribute is optional).
    assert match_graphs(plain.graph, open_.graph, names).exact
    # Sliding the bolt further is no discovery.
    assert discovery_reward(halfway, open_) == 0
    assert discovery_reward(None, open_) == discovery_reward(None, plain)


def test_configuration_survives_save_and_load(tmp_path):
    q = InstanceQFunction(config=QConfig(discount=0.8))
    halfway = RelationalState.from_edges(
        {0: {"size": "l"}, 1: {"size": "s"}}, [(0, 1, "P", "c1")], background=0
    )
    q.update(halfway, 1, "push_major", 2.0)
    path = tmp_path / "exp.json"
    q.save(path)
    assert json.loads(path.read_text())["experiences"][0]["edges"][0][4] == "c1"
    loaded = InstanceQFunction.load(path)
    assert loaded.values(halfway)[(1, "push_major")].q == pytest.approx(2.0)
    open_ = RelationalState.from_edges(
        {0: {"size": "l"}, 1: {"size": "s"}}, [(0, 1, "P", "c2")], background=0
    )
    assert loaded.values(open_) == {}  # another configuration: no experience


class LatchToy:
    """A door latched by a bolt, as perception reports it (deterministic).

    At first frame, door and bolt are one background body. ``push_major`` on it
    reveals the bolt, slid 1.3 cm (a prismatic joint); ``push_major`` on the
    bolt slides it 1.3 cm further; ``push_minor`` on the background reveals the
    door (a revolute joint) only once the bolt has slid 2 cm. Nothing else moves.
    """

    def reset(self, rng):
        self.bolt = None
        self.door = False
        return self._model()

    def _model(self):
        bodies = [_body(0, 0.2)]
        joints = []
        if self.bolt is not None:
            bodies.append(_body(1, 0.04))
            joints.append(_joint(0, 1, "prismatic", self.bolt))
        if self.door:
            bodies.append(_body(2, 0.15))
            joints.append(_joint(0, 2, "revolute", 0.6))
        return KinematicModel(bodies=tuple(bodies), joints=tuple(joints), root=0)

    def push(self, model, link, action):
        if link == 0 and action == "push_major" and self.bolt is None:
            self.bolt = 0.013
        elif link == 1 and action == "push_major":
            self.bolt += 0.013
        elif link == 0 and action == "push_minor" and self.bolt is not None and self.bolt >= 0.02:
            self.door = True
        return self._model()

    def solved(self, model):
        return self.door


def _late_pushes(policy, seed=3, trials=18):
    runs = run_experiment(
        LatchToy(), policy, np.random.default_rng(seed), trials=trials, max_pushes=20
    )
    return runs, np.mean([r.pushes for r in runs[-6:]])


def test_multi_step_planner_learns_the_unrewarded_bolt_push():
    multi = RelationalPolicy.with_config(
        QConfig(discount=0.8), include_background=True, joint_configuration=joint_displacement_level
    )
    runs, multi_late = _late_pushes(multi)
    assert all(r.solved for r in runs[-6:])
    assert multi_late <= 4.5  # the three pushes it takes, with a little exploration
    # The value of the unrewarded bolt push in the halfway state is the discounted door reward.
    halfway = RelationalState.from_edges(
        {0: {"size": "l"}, 1: {"size": "s"}}, [(0, 1, "P", "c1")], background=0
    )
    door_reward = runs[-1].rewards[-1]
    assert door_reward > 0
    bolt_push = multi.q.values(halfway)[(1, "push_major")].q
    assert bolt_push == pytest.approx(0.8 * door_reward, rel=0.2)
    # One step, with or without the attribute: the bolt push is worth nothing and the
    # planner stalls at the latch.
    for config in (None, joint_displacement_level):
        one = RelationalPolicy.with_config(
            QConfig(discount=0.0), include_background=True, joint_configuration=config
        )
        _, one_late = _late_pushes(one)
        assert one_late > 2.0 * multi_late
