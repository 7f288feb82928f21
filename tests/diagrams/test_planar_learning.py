"""The fast learning environment: pushes on perceived links reveal a planar chain."""

import numpy as np
import pytest

from diagrams.planar_learning import (
    LATCHED_DOOR_STRUCTURE,
    LatchedDoorConfig,
    PlanarChainEnvironment,
    PlanarEnvironmentConfig,
    PlanarSceneEnvironment,
    latched_door_environment,
    structure_matches,
    structure_matches_edges,
)
from learning.experiments import RandomPolicy, RelationalPolicy, run_experiment, run_trial
from learning.qfunction import QConfig
from learning.relational_state import ACTIONS, joint_displacement_level
from perception.evidence import DiscoveredBody, DiscoveredJoint, KinematicModel


def test_a_chain_is_discovered_from_perception_alone():
    env = PlanarChainEnvironment("RP")
    rng = np.random.default_rng(4)
    first = env.reset(rng)
    assert len(first.bodies) == 1  # nothing has moved yet: one body
    assert not env.solved(first)
    result = run_trial(env, RandomPolicy(), rng, max_pushes=20)
    assert result.solved
    assert "R(" in result.states[-1] and "P(" in result.states[-1]
    assert sum(result.rewards) >= 6  # two links and two joints found, at least


def test_incremental_perception_discovers_a_chain():
    """The incremental planar skill (opt-in) perceives the fast mode's chain too."""
    env = PlanarChainEnvironment("RP", config=PlanarEnvironmentConfig(incremental=True))
    rng = np.random.default_rng(4)
    assert len(env.reset(rng).bodies) == 1
    result = run_trial(env, RandomPolicy(), rng, max_pushes=20)
    assert result.solved
    assert env._analyzer._calls == result.pushes + 1  # it saw every push, once


def test_link_points_come_from_the_image_on_the_table():
    env = PlanarChainEnvironment("P")
    model = env.reset(np.random.default_rng(0))
    points = env.link_points_W(model, model.bodies[0].id)
    truth = np.vstack([b.points_W for b in env.world.scene.bodies])
    # Back-projected onto the feature plane: within a few mm of the true points.
    assert np.abs(points[:, 2] - env.config.feature_height).max() < 1e-9
    d = np.linalg.norm(points[:, None, :2] - truth[None, :, :2], axis=2).min(axis=1)
    assert np.median(d) < 0.004


def _model(kinds):
    bodies = tuple(
        DiscoveredBody(
            id=i, points=np.eye(3) * 0.01 * (i + 1), feature_ids=[3 * i, 3 * i + 1, 3 * i + 2]
        )
        for i in range(len(kinds) + 1)
    )
    joints = tuple(
        DiscoveredJoint(
            parent=i,
            child=i + 1,
            type=k,
            confidences=[0, 1, 0, 0] if k == "prismatic" else [0, 0, 1, 0],
            axis=[1, 0, 0] if k == "prismatic" else [0, 0, 1],
            point=[0, 0, 0],
        )
        for i, k in enumerate(kinds)
    )
    return KinematicModel(bodies=bodies, joints=joints, root=0)


def test_external_observer():
    assert structure_matches(_model(["revolute", "prismatic"]), "RP")
    assert structure_matches(_model(["prismatic", "revolute"]), "RP")  # same chain reversed
    assert not structure_matches(_model(["revolute", "revolute"]), "RP")
    assert not structure_matches(_model(["revolute"]), "RP")
    with pytest.raises(ValueError, match="spec"):
        PlanarChainEnvironment("RX")


def test_perceived_prismatic_coordinate_is_in_metres():
    env = PlanarChainEnvironment("P")
    rng = np.random.default_rng(2)
    model = env.reset(rng)
    start = env.world.joint_positions()["joint0"]
    for action in ACTIONS:
        model = env.push(model, model.bodies[-1].id, action)
        if model.ok and any(j.type == "prismatic" for j in model.joints):
            break
    joint = next(j for j in model.joints if j.type == "prismatic")
    moved = abs(env.world.joint_positions()["joint0"] - start)
    assert moved > 0.005
    assert abs(abs(joint.q[-1]) - moved) < 0.002
    assert joint.q_range[1] - joint.q_range[0] == pytest.approx(np.ptp(joint.q))


def test_latched_door_environment_starts_locked_and_as_one_body():
    env = latched_door_environment()
    model = env.reset(np.random.default_rng(0))
    assert len(model.bodies) == 1
    assert env.world.latched() == {"hinge": True}
    assert not env.solved(model)
    # The observer: frame -R- door and frame -P- bolt, nothing less, nothing more.
    tree = _model(["revolute", "prismatic"])
    assert structure_matches_edges(tree, LATCHED_DOOR_STRUCTURE)
    assert not structure_matches_edges(_model(["prismatic"]), LATCHED_DOOR_STRUCTURE)
    assert not structure_matches_edges(_model(["revolute", "revolute"]), LATCHED_DOOR_STRUCTURE)
    with pytest.raises(ValueError, match="structure"):
        PlanarSceneEnvironment(lambda rng: None, [(0, 1, "X")])
    with pytest.raises(ValueError, match="latch_threshold"):
        LatchedDoorConfig(latch_threshold=0.0)


@pytest.mark.slow
def test_multi_step_planner_opens_the_latched_door_the_one_step_planner_stalls():
    def late(policy):
        runs = run_experiment(
            latched_door_environment(), policy, np.random.default_rng(0), trials=10, max_pushes=25
        )
        return np.mean([r.pushes for r in runs[-4:]]), [r.solved for r in runs[-4:]]

    multi, multi_solved = late(
        RelationalPolicy.with_config(
            QConfig(discount=0.8),
            include_background=True,
            joint_configuration=joint_displacement_level,
        )
    )
    one, _ = late(RelationalPolicy.with_config(QConfig(discount=0.0), include_background=True))
    assert all(multi_solved)
    assert multi < 0.6 * one
