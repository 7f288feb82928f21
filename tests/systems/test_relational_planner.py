"""The learned planner in the slot: it rewards pushes by what they revealed and learns."""

import numpy as np
import pytest

from learning.qfunction import InstanceQFunction
from learning.relational_state import ACTIONS, RelationalState, state_from_model
from perception.evidence import DiscoveredBody, DiscoveredJoint, KinematicModel, PushCommand
from systems.relational_planner import (
    RelationalPlanner,
    RelationalPlannerConfig,
    RelationalPolicy,
)

_NONE = KinematicModel(bodies=(), joints=(), ok=False, message="no model yet")


def _box(center, size=(0.1, 0.04, 0.01), n=100, seed=0):
    rng = np.random.default_rng(seed)
    return np.asarray(center) + (rng.random((n, 3)) - 0.5) * np.asarray(size)


def _scissors():
    bodies = (
        DiscoveredBody(id=0, points=_box((0.6, 0.0, 0.005)), feature_ids=np.arange(100)),
        DiscoveredBody(id=1, points=_box((0.6, 0.1, 0.005)), feature_ids=np.arange(100, 200)),
    )
    joint = DiscoveredJoint(
        parent=0,
        child=1,
        type="revolute",
        confidences=[0, 0, 1, 0],
        axis=[0, 0, 1],
        point=[0.6, 0.05, 0.0],
    )
    return KinematicModel(bodies=bodies, joints=(joint,), root=-1, frame="world")


def _eval(planner, model, links, k):
    ctx = planner.CreateDefaultContext()
    planner.GetInputPort("kinematic_model").FixValue(ctx, model)
    planner.GetInputPort("link_points_W").FixValue(ctx, links)
    planner.GetInputPort("interaction").FixValue(ctx, k)
    return planner.GetOutputPort("command").Eval(ctx)


def test_first_push_on_the_whole_object_then_learning_from_the_reward():
    planner = RelationalPlanner(config=RelationalPlannerConfig(seed=3))
    whole = {0: np.vstack([_box((0.6, 0.0, 0.005)), _box((0.6, 0.1, 0.005), seed=1)])}
    first = _eval(planner, _NONE, whole, 0)
    assert isinstance(first, PushCommand) and first.link == 0
    # The same interaction again: the same command, nothing learned twice.
    again = _eval(planner, _NONE, whole, 0)
    np.testing.assert_allclose(again.contact_point_W, first.contact_point_W)
    assert planner.policy.rewards == []
    # The push revealed a second link and a revolute joint: 3 (link, property, joint).
    links = {0: _box((0.6, 0.0, 0.005)), 1: _box((0.6, 0.1, 0.005))}
    second = _eval(planner, _scissors(), links, 1)
    assert len(planner.policy.rewards) == 1 and planner.policy.rewards[0] >= 3
    assert second.link in (0, 1)
    # The first push's experience is stored against the one-link state it saw.
    values = planner.policy.q.values(RelationalState.from_edges({0: {"size": "l"}}, []))
    assert (0, first.action) in values and values[(0, first.action)].q >= 3


def test_never_pushes_a_link_that_does_not_exist():
    planner = RelationalPlanner()
    # The model knows links 0 and 1 but only link 1 has points to push.
    cmd = _eval(planner, _scissors(), {1: _box((0.6, 0.1, 0.005))}, 0)
    assert cmd.link == 1
    assert _eval(RelationalPlanner(), _scissors(), {}, 0) is None
    with pytest.raises(ValueError, match="interaction"):
        RelationalPolicy()(_scissors(), {1: _box((0.6, 0.1, 0.005))}, -1)


def test_prior_experience_is_used():
    q = InstanceQFunction()
    policy = RelationalPolicy(q, config=RelationalPlannerConfig(seed=0))
    links = {0: _box((0.6, 0.0, 0.005)), 1: _box((0.6, 0.1, 0.005))}
    # Teach: pushing link 1 across (push_minor) pays; everything else has been tried.
    state = state_from_model(_scissors())
    for link in (0, 1):
        for a in ACTIONS:
            q.update(state, link, a, 5.0 if (link, a) == (1, "push_minor") else 0.0)
    picks = {
        (policy(_scissors(), links, k).link, policy(_scissors(), links, k).action) for k in range(5)
    }
    assert picks == {(1, "push_minor")}
