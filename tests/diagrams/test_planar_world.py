"""The Drake planar world of the fast learning mode: pushes move the joints they should."""

import math

import numpy as np
import pytest

from diagrams.planar_learning import LatchedDoorConfig, latched_door_scene
from diagrams.planar_world import FingerStroke, PlanarWorld, PlanarWorldConfig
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
    pivot = scene.joints[0].point_W
    c, s = np.cos(q), np.sin(q)
    tip_now = pivot + np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ (tip - pivot)
    world.push(tip_now, pivot - tip_now)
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


def _latched_door_world(seed=0):
    door = LatchedDoorConfig(yaw_range=0.0)
    scene = latched_door_scene(np.random.default_rng(seed), config=door)
    world = PlanarWorld(
        scene,
        top_down_camera(),
        np.random.default_rng(seed + 1),
        latches={"hinge": ("bolt", door.latch_threshold)},
        joint_damping={"bolt": door.bolt_damping},
    )
    return scene, world


def test_latch_holds_the_door_until_the_bolt_has_slid():
    scene, world = _latched_door_world()
    door_tip = scene.bodies[1].points_W[np.argmax(scene.bodies[1].points_W[:, 1])]
    bolt_centre = scene.bodies[2].points_W.mean(axis=0)
    assert world.latched() == {"hinge": True}
    for direction in ([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]):
        world.push(door_tip, direction)
        assert abs(world.joint_positions()["hinge"]) < 2e-3  # locked: it does not turn
    # One push slides the stiff bolt part of the way: still latched.
    world.push(bolt_centre, [1.0, 0.0, 0.0])
    slid = world.joint_positions()["bolt"]
    assert 0.005 < slid < 0.02
    assert world.latched() == {"hinge": True}
    world.push(door_tip, [1.0, 0.0, 0.0])
    assert abs(world.joint_positions()["hinge"]) < 2e-3
    # A second push past the threshold frees the door, which then swings.
    world.push(bolt_centre + [slid, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert world.joint_positions()["bolt"] >= 0.02
    assert world.latched() == {"hinge": False}
    world.push(door_tip, [1.0, 0.0, 0.0])
    assert abs(world.joint_positions()["hinge"]) > 0.1
    # Setting the configuration takes the key's reference anew: latched again.
    world.set_joint_positions({"hinge": 0.0})
    assert world.latched() == {"hinge": True}


def test_latch_arguments_are_checked():
    scene, _ = _latched_door_world()
    cam, rng = top_down_camera(), np.random.default_rng(0)
    with pytest.raises(ValueError, match="no revolute or prismatic joint 'knob'"):
        PlanarWorld(scene, cam, rng, latches={"hinge": ("knob", 0.02)})
    with pytest.raises(ValueError, match="its own key"):
        PlanarWorld(scene, cam, rng, latches={"hinge": ("hinge", 0.02)})
    with pytest.raises(ValueError, match="positive threshold"):
        PlanarWorld(scene, cam, rng, latches={"hinge": ("bolt", 0.0)})
    with pytest.raises(ValueError, match="joint_damping"):
        PlanarWorld(scene, cam, rng, joint_damping={"bolt": -1.0})


def test_a_push_far_from_the_base_leaves_the_far_joints_still():
    """Table friction: turning a joint near the base would drag every link beyond
    it over the table, so a push on the last link moves the joints next to it."""
    _, world = _world("RRRR")
    tip_link = world.scene.bodies[4].points_W.mean(axis=0)
    world.push(tip_link, [0.0, 1.0, 0.0])
    q = world.joint_positions()
    assert max(abs(q["joint2"]), abs(q["joint3"])) > 0.05
    assert abs(q["joint0"]) < 0.02 and abs(q["joint1"]) < 0.05


def test_sliding_a_link_leaves_the_links_beyond_it_on_the_table():
    """Frictionless prismatic joints: the links beyond a pushed one stay where the
    table holds them (the next joint slides back), and the finger travels
    push_distance."""
    _, world = _world("PPPP")
    c = world.scene.bodies[1].points_W.mean(axis=0)
    motion = world.push(c, [1.0, 0.0, 0.0])
    q = world.joint_positions()
    travel = world.config.push_distance
    assert q["joint0"] == pytest.approx(travel, abs=0.3 * travel)
    assert q["joint0"] + q["joint1"] == pytest.approx(0.0, abs=0.1 * travel)
    assert abs(q["joint2"]) < 0.05 * travel and abs(q["joint3"]) < 0.05 * travel
    # The table stops the links once the finger stops: the last frames agree.
    assert abs(motion.q["joint0"][-1] - motion.q["joint0"][-2]) < 1e-3


def test_finger_stroke_pushes_never_pulls_and_is_force_limited():
    stroke = FingerStroke(
        body_index=1,
        p_BQ=np.zeros(3),
        start_W=np.zeros(3),
        direction_W=np.array([1.0, 0.0, 0.0]),
        t0=1.0,
        speed=0.05,
        distance=0.03,
        stiffness=100.0,
        damping=1.0,
        max_force=0.3,
    )
    # 0.2 s in the finger is 1 cm ahead, moving at 5 cm/s: k * 0.01 + c * 0.05.
    assert stroke.force(1.2, 0.0, 0.0) == pytest.approx(0.3)  # 1 + 0.05 N, capped
    assert stroke.force(1.2, 0.008, 0.05) == pytest.approx(100 * 0.002)
    # A contact point ahead of the finger is not pulled back.
    assert stroke.force(1.2, 0.02, 0.05) == 0.0
    # After its travel the finger stands at 3 cm.
    assert stroke.force(2.0, 0.029, 0.0) == pytest.approx(0.1)


def test_table_friction_config_is_checked():
    with pytest.raises(ValueError, match="table_friction"):
        PlanarWorldConfig(table_friction=-0.1)
    with pytest.raises(ValueError, match="push_distance"):
        PlanarWorldConfig(push_distance=0.0)
    with pytest.raises(ValueError, match="friction_velocity"):
        PlanarWorldConfig(friction_velocity=0.0)
    assert PlanarWorldConfig().push_duration == pytest.approx(0.6)


def _reference_table_forces(friction, poses, velocities, stroke, t):
    """TableFriction's forces written plainly with Drake's and numpy's own operations."""
    out = []
    if stroke is not None:
        X, V = poses[stroke.body_index], velocities[stroke.body_index]
        r_W = X.rotation().matrix() @ stroke.p_BQ
        d = stroke.direction_W
        v_Q = V.translational() + np.cross(V.rotational(), r_W)
        f = stroke.force(t, float(d @ (X.translation() + r_W - stroke.start_W)), float(d @ v_Q))
        out.append((stroke.body_index, np.r_[np.zeros(3), f * d]))
    for index, c_B, normal, radius in friction._bodies:
        r = poses[index].rotation().multiply(c_B)
        V = velocities[index]
        w_z, v = V.rotational()[2], V.translational()
        vx, vy = v[0] - w_z * r[1], v[1] + w_z * r[0]
        speed = math.hypot(vx, vy)
        scale = -normal * math.tanh(speed / friction._v_s) / speed if speed > 0.0 else 0.0
        moment = -normal * radius * math.tanh(w_z * radius / friction._v_s)
        out.append((index, np.array([0.0, 0.0, moment, scale * vx, scale * vy, 0.0])))
    return out


def test_table_friction_forces_are_exactly_the_plain_computation():
    """The per-step force computation (written for speed) gives bit for bit the
    forces of the plain formulas, in random states, with and without a finger."""
    from pydrake.common.value import AbstractValue

    from diagrams.planar_world import TableFriction

    _, world = _world("PRPRPRP")
    rng = np.random.default_rng(3)
    diagram, root = world._diagram, world._simulator.get_mutable_context()
    friction = next(s for s in diagram.GetSystems() if isinstance(s, TableFriction))
    plant_context = world._context
    context = friction.GetMyContextFromRoot(root)
    for trial in range(6):
        world._plant.SetPositions(
            plant_context, rng.uniform(-0.5, 0.5, world._plant.num_positions())
        )
        world._plant.SetVelocities(plant_context, rng.normal(0, 0.1, world._plant.num_velocities()))
        stroke = None
        if trial % 2:
            stroke = FingerStroke(
                body_index=int(world._bodies[1 + trial].index()),
                p_BQ=rng.normal(0, 0.02, 3),
                start_W=rng.normal(0, 0.2, 3),
                direction_W=np.array([np.cos(trial), np.sin(trial), 0.0]),
                t0=-0.1,
                speed=0.05,
                distance=0.03,
                stiffness=100.0,
                damping=1.0,
                max_force=0.3,
            )
        diagram.get_input_port(0).FixValue(root, AbstractValue.Make(stroke))
        got = friction.get_output_port(0).Eval(context)
        want = _reference_table_forces(
            friction,
            friction.get_input_port(0).Eval(context),
            friction.get_input_port(1).Eval(context),
            stroke,
            context.get_time(),
        )
        assert len(got) == len(want)
        for g, (index, F) in zip(got, want, strict=True):
            assert int(g.body_index) == index
            np.testing.assert_array_equal(g.F_Bq_W.get_coeffs(), F)
