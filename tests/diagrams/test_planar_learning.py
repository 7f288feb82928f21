"""The fast learning environment: pushes on perceived links reveal a planar chain."""

import numpy as np
import pytest

from diagrams.planar_learning import PlanarChainEnvironment, structure_matches
from learning.experiments import RandomPolicy, run_trial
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
