"""The Drake planar world of the fast learning mode: pushes move the joints they should."""

import numpy as np
import pytest

from diagrams.planar_world import PlanarWorld, PlanarWorldConfig
from perception.synthetic import door_scene, planar_chain_scene, top_down_camera


def _world(spec, seed=0, **config):
    scene = planar_chain_scene(
        spec, np.random.default_rng(seed), yaw=0.0, bend=(0.0, 0.0), moving_base=False
    )
    world = PlanarWorld(
        scene,
        top_down_camera(),
        np.random.default_rng(seed + 1),
        config=PlanarWorldConfig(**config),
    )
    return scene, world


def test_push_across_a_revolute_link_turns_its_joint():
    scene, world = _world("R")
    tip = scene.bodies[1].points_W[np.argmax(scene.bodies[1].points_W[:, 0])]
    assert world.body_at(tip) == 1
    seq = world.observe_motion(world.push(tip, [0.0, 1.0, 0.0]))
    q = world.joint_positions()["joint0"]
    assert q > 0.05  # counter-clockwise about +z for a push toward +y at the tip
    assert seq.tracks.num_frames == world.config.frames_per_push
    # The tracks show the child's features turning about the pivot, the base still.
    base = seq.labels == 0
    moved = np.linalg.norm(seq.points_C[:, -1] - seq.points_C[:, 0], axis=1)
    assert np.all(moved[base] < 1e-9)
    assert np.median(moved[seq.labels == 1]) > 1e-3
    # A push along the link (through the pivot) has no leverage on the joint.
    world.push(tip, [-1.0, 0.0, 0.0])
    assert world.joint_positions()["joint0"] == pytest.approx(q, abs=0.02)


def test_prismatic_joint_slides_only_along_its_axis():
    scene, world = _world("P")
    c = scene.bodies[1].points_W.mean(axis=0)
    world.push(c, [0.0, 1.0, 0.0])
    assert abs(world.joint_positions()["joint0"]) < 1e-3
    world.push(c, [1.0, 0.0, 0.0])
    assert world.joint_positions()["joint0"] > 5e-3
    # Joint limits hold under repeated pushes.
    for _ in range(10):
        world.push(c, [1.0, 0.0, 0.0])
    assert world.joint_positions()["joint0"] <= world.config.prismatic_limit + 1e-3


def test_bad_input():
    scene, world = _world("R")
    with pytest.raises(ValueError, match="direction in the table plane"):
        world.push([0.6, 0.0, 0.0], [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        world.push([np.nan, 0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="planar scene"):
        PlanarWorld(
            door_scene(np.random.default_rng(0)), top_down_camera(), np.random.default_rng(0)
        )
    with pytest.raises(ValueError, match="push_force"):
        PlanarWorldConfig(push_force=0.0)
