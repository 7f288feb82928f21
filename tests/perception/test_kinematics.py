"""Tests of perception/kinematics.py on synthetic multi-body scenes with known structure."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest

from perception.evidence import (
    BodyMotion,
    BodyMotions,
    DiscoveredBody,
    DiscoveredJoint,
    KinematicModel,
)
from perception.joint_fitting import body_poses
from perception.kinematics import (
    KinematicsConfig,
    analyze_kinematic_structure,
    estimate_kinematic_structure,
    explain_by_joint,
    merge_kinematic_models,
    update_kinematic_model,
)
from tests.perception.test_joint_fitting import (
    axis_angle_error_deg,
    box_cloud,
    line_distance,
    rotation,
    transform,
)


@dataclass
class Scene:
    motions: BodyMotions
    truth: dict  # body id -> (parent, type, axis, point)
    trajectories: dict  # body id -> (M, T, 3) noiseless


def smooth(num_frames):
    return 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, num_frames))


def cabinet_scene(
    rng: np.random.Generator,
    *,
    num_frames: int = 50,
    noise: float = 0.001,
    move_base: bool = False,
    door: float = 1.0,
    drawer: float = 1.0,
    extra_piece: bool = False,
    free_box: bool = False,
    background: bool = True,
    scales: dict | None = None,
    X_WC: np.ndarray | None = None,
) -> Scene:
    """A cabinet (base 1) with a door (2, revolute) and a drawer (3, prismatic).

    Optional: a static background (0, a plane), an over-segmented piece of the base (4,
    rigid), a free box (5) sliding on its own. ``door`` and ``drawer`` scale how far those
    joints move (0 = not actuated). ``scales``: body id -> monocular reconstruction scale.
    """
    s = smooth(num_frames)
    centre = np.array([0.05, 0.05, 0.9])
    base_pts = box_cloud(rng, 60, centre, np.array([0.3, 0.25, 0.2]))
    hinge_axis = rotation([1.0, 0.0, 0.0], 0.3) @ np.array([0.0, 1.0, 0.0])
    hinge_point = centre + np.array([0.16, 0.0, -0.1])
    door_pts = box_cloud(rng, 50, hinge_point + np.array([0.12, 0.0, 0.0]), [0.22, 0.2, 0.02])
    slide_axis = np.array([0.0, 0.0, -1.0])
    drawer_pts = box_cloud(rng, 50, centre + np.array([-0.05, 0.1, -0.12]), [0.2, 0.08, 0.15])
    Xb = np.tile(np.eye(4), (num_frames, 1, 1))
    if move_base:
        for t in range(num_frames):
            R = rotation([0.2, 1.0, 0.1], np.deg2rad(15) * s[t])
            # Slides on a curved path while turning: not a motion about one fixed axis.
            d = np.array([0.08 * s[t] ** 2, 0.02 * s[t], 0.05 * np.sin(np.pi * s[t])])
            Xb[t] = transform(R, centre - R @ centre + d)
    poses = {1: Xb}
    pts = {1: base_pts, 2: door_pts, 3: drawer_pts}
    truth = {
        2: (1, "revolute", hinge_axis, hinge_point),
        3: (1, "prismatic", slide_axis, None),
    }
    q_door = np.deg2rad(50) * door * s
    q_drawer = 0.12 * drawer * s
    poses[2] = np.array(
        [
            Xb[t]
            @ transform(
                rotation(hinge_axis, q_door[t]),
                hinge_point - rotation(hinge_axis, q_door[t]) @ hinge_point,
            )
            for t in range(num_frames)
        ]
    )
    poses[3] = np.array(
        [Xb[t] @ transform(None, q_drawer[t] * slide_axis) for t in range(num_frames)]
    )
    if background:
        bg = rng.uniform([-0.5, -0.3, 0.0], [0.5, 0.3, 0.0], size=(80, 3))
        bg = bg @ rotation([1.0, 0.0, 0.0], -1.0).T + np.array([0.0, 0.2, 1.2])
        pts[0] = bg
        poses[0] = np.tile(np.eye(4), (num_frames, 1, 1))
    if extra_piece:
        pts[4] = box_cloud(rng, 30, centre + np.array([-0.1, -0.1, 0.05]), [0.1, 0.1, 0.05])
        poses[4] = Xb
        truth[4] = (1, "rigid", None, None)
    if free_box:
        c5 = centre + np.array([-0.35, 0.05, 0.0])
        pts[5] = box_cloud(rng, 40, c5, [0.1, 0.1, 0.1])
        frames = []
        for t in range(num_frames):
            # Tumbles while it slides: a wobble about a second axis, not one fixed axis.
            R = rotation([0.3, 1.0, 0.2], np.deg2rad(40) * s[t]) @ rotation(
                [1.0, 0.0, 0.3], 0.4 * np.sin(3 * np.pi * s[t])
            )
            d = np.array([-0.08, 0.02, 0.05]) * s[t] + np.array([0.0, 0.03, 0.0]) * s[t] ** 3
            frames.append(transform(R, c5 - R @ c5 + d))
        poses[5] = np.array(frames)
        truth[5] = (None, "disconnected", None, None)
    bodies = []
    trajectories = {}
    for b in sorted(pts):
        X = poses[b]
        traj = np.einsum("tij,mj->mti", X[:, :3, :3], pts[b]) + X[:, :3, 3][None]
        trajectories[b] = traj
        lam = 1.0 if scales is None else scales.get(b, 1.0)
        noisy = lam * (traj + rng.normal(0, noise, traj.shape))
        P = body_poses(noisy)
        bodies.append(
            BodyMotion(
                body=b,
                feature_rows=np.arange(len(pts[b])) + 1000 * b,
                points=noisy[:, 0],
                poses=P,
                scale_known=scales is None,
            )
        )
    motions = BodyMotions(
        bodies=tuple(bodies),
        t=np.arange(num_frames) / 30.0,
        mode="rgbd" if scales is None else "monocular",
        X_WC=X_WC,
    )
    return Scene(motions, truth, trajectories)


def joint_of(model: KinematicModel, child: int):
    found = [j for j in model.joints if j.child == child]
    assert len(found) == 1, (child, model.joints)
    return found[0]


def test_static_cabinet_with_door_and_drawer():
    rng = np.random.default_rng(0)
    scene = cabinet_scene(rng, background=False)
    model = estimate_kinematic_structure(scene.motions)
    assert model.ok, model.message
    assert model.root == 1
    assert model.body(1).static and not model.body(2).static
    door = joint_of(model, 2)
    assert door.parent == 1 and door.type == "revolute"
    assert axis_angle_error_deg(door.axis, scene.truth[2][2]) < 2.0
    assert line_distance(door.point, door.axis, scene.truth[2][3], scene.truth[2][2]) < 0.01
    assert door.q_range[1] - door.q_range[0] == pytest.approx(np.deg2rad(50), abs=0.03)
    drawer = joint_of(model, 3)
    assert drawer.parent == 1 and drawer.type == "prismatic"
    assert axis_angle_error_deg(drawer.axis, scene.truth[3][2]) < 2.0
    assert drawer.q_range[1] - drawer.q_range[0] == pytest.approx(0.12, abs=0.005)
    assert drawer.confidences[1] == drawer.confidences.max()


def test_moving_cabinet_with_background_piece_and_free_box():
    rng = np.random.default_rng(1)
    scene = cabinet_scene(rng, move_base=True, extra_piece=True, free_box=True)
    est = analyze_kinematic_structure(scene.motions)
    model = est.model
    assert model.ok, model.message
    # The background plane is static and the root.
    assert model.root == 0 and model.body(0).static
    # Over-segmentation corrected: piece 4 merged into the base 1.
    assert est.merged == {1: (1, 4)}
    assert 4 not in {b.id for b in model.bodies}
    assert len(model.body(1).points) == 60 + 30
    assert "1 <- [1, 4]" in model.message
    # The cabinet slid freely over the table; door and drawer hang from it.
    assert joint_of(model, 1).type == "disconnected" and joint_of(model, 1).parent == 0
    door, drawer = joint_of(model, 2), joint_of(model, 3)
    assert (door.parent, door.type) == (1, "revolute")
    assert (drawer.parent, drawer.type) == (1, "prismatic")
    assert axis_angle_error_deg(door.axis, scene.truth[2][2]) < 2.0
    assert line_distance(door.point, door.axis, scene.truth[2][3], scene.truth[2][2]) < 0.01
    assert axis_angle_error_deg(drawer.axis, scene.truth[3][2]) < 2.0
    # The free box is disconnected from everything: a floating body under the root.
    box = joint_of(model, 5)
    assert box.type == "disconnected" and box.parent == 0
    assert est.pair_fits[(1, 5)].type == "disconnected"


def test_no_static_body_roots_at_the_world():
    rng = np.random.default_rng(2)
    scene = cabinet_scene(rng, move_base=True, background=False)
    model = estimate_kinematic_structure(scene.motions)
    assert model.root == -1
    assert not any(b.static for b in model.bodies)
    base = joint_of(model, 1)
    assert base.parent == -1 and base.type == "disconnected"
    assert joint_of(model, 2).type == "revolute" and joint_of(model, 3).type == "prismatic"


def test_world_frame_when_the_camera_pose_is_known():
    rng = np.random.default_rng(3)
    X_WC = transform(rotation([1.0, 0.0, 0.0], -2.0), np.array([0.6, -0.8, 0.75]))
    scene = cabinet_scene(rng, background=False, X_WC=X_WC)
    model = estimate_kinematic_structure(scene.motions)
    assert model.frame == "world"
    door = joint_of(model, 2)
    axis_W = X_WC[:3, :3] @ scene.truth[2][2]
    point_W = X_WC[:3, :3] @ scene.truth[2][3] + X_WC[:3, 3]
    assert axis_angle_error_deg(door.axis, axis_W) < 2.0
    assert line_distance(door.point, door.axis, point_W, axis_W) < 0.01
    p_W = scene.trajectories[1][:, 0] @ X_WC[:3, :3].T + X_WC[:3, 3]
    assert np.abs(model.body(1).points - p_W).max() < 0.005


@pytest.mark.slow
def test_monocular_scales_the_tree_to_the_root():
    rng = np.random.default_rng(4)
    scene = cabinet_scene(
        rng,
        move_base=True,
        background=False,
        noise=0.0005,
        num_frames=30,
        scales={2: 1 / 0.8, 3: 1 / 1.2},
    )
    est = analyze_kinematic_structure(scene.motions)
    model = est.model
    assert not model.scale_known
    assert joint_of(model, 2).type == "revolute"
    assert est.scales[2] == pytest.approx(0.8, abs=0.02)
    # The door's points are back at the base's scale.
    np.testing.assert_allclose(model.body(2).points, scene.trajectories[2][:, 0], atol=0.02)


def test_nothing_moved_and_no_usable_body_are_not_ok():
    rng = np.random.default_rng(5)
    scene = cabinet_scene(rng, door=0.0, drawer=0.0, background=False)
    model = estimate_kinematic_structure(scene.motions)
    assert not model.ok and "nothing moved" in model.message
    bad = BodyMotions(
        bodies=(
            BodyMotion(
                body=0,
                feature_rows=np.arange(4),
                points=np.zeros((4, 3)),
                poses=np.tile(np.eye(4), (3, 1, 1)),
                scale_known=True,
            ),
        ),
        t=np.arange(3.0),
        mode="rgbd",
    )
    model = estimate_kinematic_structure(bad)
    assert not model.ok and "no usable body" in model.message and "4 points" in model.message
    with pytest.raises(ValueError, match="body_motions: expected a BodyMotions"):
        estimate_kinematic_structure("not motions")
    with pytest.raises(ValueError, match="static_motion"):
        KinematicsConfig(static_motion=-1.0)


def test_evidence_accumulates_over_interactions():
    """Push 1 opens the door only, push 2 the drawer only: the model keeps both joints."""
    rng = np.random.default_rng(6)
    first = estimate_kinematic_structure(cabinet_scene(rng, background=False, drawer=0.0).motions)
    assert joint_of(first, 2).type == "revolute" and joint_of(first, 3).type != "prismatic"
    second_scene = cabinet_scene(rng, background=False, door=0.0)
    model = update_kinematic_model(first, second_scene.motions)
    assert joint_of(model, 2).type == "revolute"
    assert joint_of(model, 3).type == "prismatic"
    assert "kept the earlier revolute joint of body 2" in model.message
    assert not model.body(2).static and model.body(1).static
    # Newer motion evidence replaces older one and widens the observed range.
    third = estimate_kinematic_structure(cabinet_scene(rng, background=False, door=0.5).motions)
    merged = merge_kinematic_models(model, third)
    door = joint_of(merged, 2)
    assert door.type == "revolute"
    assert door.q_range[1] - door.q_range[0] > np.deg2rad(24)
    # Not-ok models do not erase evidence.
    empty = KinematicModel(bodies=(), joints=(), ok=False, message="no tracks yet")
    assert merge_kinematic_models(model, empty).joints == model.joints
    assert merge_kinematic_models(empty, model) is model
    assert update_kinematic_model(None, second_scene.motions).ok


def test_an_earlier_joint_explains_a_push_that_barely_moved_it():
    """Push 1 opens the door 50 deg; push 2 turns it 5 deg, too little for a free fit (a
    circle through arcs of a few mm: "disconnected", with evidence against the joint).
    Tested with its own axis, the earlier joint explains push 2 and stays, its range
    widened; with the test off the door came out free."""
    rng = np.random.default_rng(6)
    first = estimate_kinematic_structure(cabinet_scene(rng, background=False, drawer=0.0).motions)
    hinge = joint_of(first, 2)
    assert hinge.type == "revolute"
    nudge = cabinet_scene(rng, background=False, drawer=0.0, door=0.1).motions
    off = KinematicsConfig(hypothesis_tolerance_m=0.0)
    assert joint_of(estimate_kinematic_structure(nudge), 2).type == "disconnected"
    assert joint_of(update_kinematic_model(first, nudge, config=off), 2).type == "disconnected"
    est = analyze_kinematic_structure(nudge, previous=first)
    kept = joint_of(est.model, 2)
    assert kept.type == "revolute" and kept.parent == 1
    assert np.allclose(kept.axis, hinge.axis) and np.allclose(kept.point, hinge.point)
    assert np.degrees(kept.q_range[1]) == pytest.approx(5.0, abs=0.3)
    assert "explains this push" in kept.evidence and "body 2" in est.model.message
    model = update_kinematic_model(first, nudge)
    door = joint_of(model, 2)
    assert door.type == "revolute"
    assert np.degrees(door.q_range[1] - door.q_range[0]) > 50.0  # 50 deg, then 5 more
    # A joint this push's own fit agrees with is fitted afresh, not kept.
    again = cabinet_scene(rng, background=False, drawer=0.0, door=0.5).motions
    assert (
        "explains"
        not in joint_of(analyze_kinematic_structure(again, previous=first).model, 2).evidence
    )
    # Monocular motions are not tested (no metric residual).
    mono = dataclasses.replace(nudge, mode="monocular")
    assert "explains" not in analyze_kinematic_structure(mono, previous=first).model.message


def test_explain_by_joint_fits_one_coordinate_of_a_known_joint():
    rng = np.random.default_rng(3)
    n, frames = 40, 20
    axis = np.array([0.0, 0.0, 1.0])
    hinge = np.array([0.1, 0.0, 0.0])
    parent = np.repeat(box_cloud(rng, n, np.zeros(3), [0.2, 0.2, 0.02])[:, None], frames, 1)
    pts = box_cloud(rng, n, hinge + np.array([0.1, 0.0, 0.0]), [0.15, 0.05, 0.02])
    q_true = np.linspace(0.0, 0.3, frames)
    child = np.stack(
        [(pts - hinge) @ rotation(axis, q).T + hinge for q in q_true], axis=1
    ) + rng.normal(0.0, 0.0005, (n, frames, 3))
    e = explain_by_joint(parent, child, "revolute", axis, hinge)
    assert np.allclose(e.q, q_true, atol=0.005)
    assert e.rms_joint < e.rms_free + 0.0005 and e.motion > 0.003  # 0.5 mm noise
    # The same motion about an axis 5 cm away is explained far worse (a turn of a few
    # degrees could not tell: 5 cm x 0.05 rad is 2.5 mm).
    wrong = explain_by_joint(parent, child, "revolute", axis, hinge + [0.0, 0.05, 0.0])
    assert wrong.rms_joint > e.rms_joint + 0.002
    # Prismatic: the displacement along the axis.
    slide = parent[:, :1] + np.linspace(0.0, 0.01, frames)[None, :, None] * [1.0, 0.0, 0.0]
    p = explain_by_joint(parent, slide + [0.0, 0.0, 0.1], "prismatic", [2.0, 0.0, 0.0])
    assert p.q[-1] == pytest.approx(0.01) and p.rms_joint < 1e-9
    assert explain_by_joint(parent, child[:3], "revolute", axis, hinge) is None
    with pytest.raises(ValueError, match="joint_type"):
        explain_by_joint(parent, child, "rigid", axis, hinge)
    with pytest.raises(ValueError, match="axis"):
        explain_by_joint(parent, child, "revolute", [0.0, 0.0, 0.0], hinge)
    with pytest.raises(ValueError, match="point"):
        explain_by_joint(parent, child, "revolute", axis, None)
    with pytest.raises(ValueError, match="hypothesis_tolerance_m"):
        KinematicsConfig(hypothesis_tolerance_m=-1.0)


def _synthetic_model(scene_name: str, seed: int):
    """Engineer D's synthetic tracks -> engineer G's RGB-D shape and motion -> structure."""
    from perception import synthetic
    from perception.evidence import Segmentation
    from perception.shape_motion import estimate_shape_and_motion

    rng = np.random.default_rng(seed)
    scene = getattr(synthetic, scene_name)(rng)
    motion = synthetic.random_motion(scene, rng)
    seq = synthetic.generate(
        scene,
        motion,
        synthetic.default_camera(),
        rng,
        noise_px=0.5,
        depth_noise_m=0.001,
        bad_fraction=0.05,
    )
    seg = Segmentation(feature_ids=seq.tracks.ids, labels=seq.labels, num_bodies=seq.num_bodies)
    motions = estimate_shape_and_motion(seq.tracks, seg, mode="rgbd")
    model = estimate_kinematic_structure(motions, config=KinematicsConfig(to_world=False))
    return seq, model


def _check_against_truth(seq, model):
    assert model.ok, model.message
    for truth in seq.joints:
        found = [j for j in model.joints if (j.parent, j.child) == (truth.parent, truth.child)]
        assert len(found) == 1, (truth, model.joints)
        j = found[0]
        assert j.type == truth.type
        assert axis_angle_error_deg(j.axis, truth.axis_C) < 2.0
        if truth.type == "revolute":
            assert line_distance(j.point, j.axis, truth.point_C, truth.axis_C) < 0.01


def test_laptop_from_synthetic_tracks_end_to_end():
    """The screen's hinge is found on the keyboard (which it touches), not on the table."""
    seq, model = _synthetic_model("laptop_scene", 1)
    _check_against_truth(seq, model)


@pytest.mark.slow
@pytest.mark.parametrize("scene_name", ["door_scene", "drawer_scene", "laptop_scene"])
@pytest.mark.parametrize("seed", range(3))
def test_catalog_like_scenes_from_synthetic_tracks(scene_name, seed):
    seq, model = _synthetic_model(scene_name, seed)
    _check_against_truth(seq, model)


def test_joint_kept_when_its_parent_changes_between_interactions():
    """Push 1 opens the door (its hinge is on the static cabinet, body 1, beside a static
    background 0); push 2 moves only the drawer, so the unmoved door is just static and
    the new tree fixes it to the root 0, another parent. The hinge must survive; a later
    push that moves the door again replaces it with the new evidence."""
    rng = np.random.default_rng(11)
    first = estimate_kinematic_structure(cabinet_scene(rng, drawer=0.0).motions)
    hinge = joint_of(first, 2)
    assert hinge.type == "revolute" and hinge.parent == 1
    second = estimate_kinematic_structure(cabinet_scene(rng, door=0.0).motions)
    assert joint_of(second, 2).type == "rigid" and joint_of(second, 2).parent == 0
    model = merge_kinematic_models(first, second)
    door = joint_of(model, 2)
    assert door.type == "revolute" and door.parent == 1
    np.testing.assert_allclose(door.axis, hinge.axis)  # static parent: same geometry
    np.testing.assert_allclose(door.point, hinge.point)
    assert joint_of(model, 3).type == "prismatic"
    assert not model.body(2).static
    # Over several interactions: a third push that moves nothing keeps both joints.
    third = estimate_kinematic_structure(cabinet_scene(rng, door=0.0, drawer=0.0).motions)
    model = merge_kinematic_models(model, third)
    assert joint_of(model, 2).type == "revolute" and joint_of(model, 3).type == "prismatic"
    # New motion evidence of the door replaces the kept joint.
    fourth = estimate_kinematic_structure(cabinet_scene(rng, door=0.5, drawer=0.0).motions)
    model = merge_kinematic_models(model, fourth)
    door, now = joint_of(model, 2), joint_of(fourth, 2)
    assert door.type == now.type == "revolute" and door.parent == now.parent
    np.testing.assert_allclose(door.axis, now.axis)
    np.testing.assert_allclose(door.q, now.q)
    assert joint_of(model, 3).type == "prismatic"


def _hand_body(i, *, static=False, offset=0.0):
    pts = np.random.default_rng(i).uniform(-0.05, 0.05, (12, 3)) + offset
    return DiscoveredBody(id=i, points=pts, feature_ids=np.arange(12) + 100 * i, static=static)


def _hand_joint(parent, child, kind):
    conf = {"rigid": [0, 0, 0, 0], "disconnected": [0, 0, 0, 1], "revolute": [0, 0, 1, 0]}
    extra = {}
    if kind == "revolute":
        extra = {"axis": np.array([0.0, 0.0, 1.0]), "point": np.array([0.1, 0.0, 0.0])}
    return DiscoveredJoint(
        parent=parent, child=child, type=kind, confidences=np.array(conf[kind], float), **extra
    )


def test_a_free_body_stays_free_when_a_later_push_leaves_it_still():
    """Push 1 slid body 1 (a cabinet) over the table (static root 0): disconnected. Push 2
    moved nothing, so body 1 is just static, fixed to the root: it stays free."""
    first = KinematicModel(
        bodies=(_hand_body(0, static=True), _hand_body(1, offset=0.3)),
        joints=(_hand_joint(0, 1, "disconnected"),),
        root=0,
        frame="world",
    )
    second = KinematicModel(
        bodies=(_hand_body(0, static=True), _hand_body(1, static=True, offset=0.3)),
        joints=(_hand_joint(0, 1, "rigid"),),
        root=0,
        frame="world",
    )
    model = merge_kinematic_models(first, second)
    assert joint_of(model, 1).type == "disconnected" and joint_of(model, 1).parent == 0
    assert not model.body(1).static and model.body(0).static
    # Evidence of a joint replaces the freedom.
    third = dataclasses.replace(second, joints=(_hand_joint(0, 1, "revolute"),))
    assert joint_of(merge_kinematic_models(model, third), 1).type == "revolute"


def test_a_free_base_that_becomes_the_still_root_is_free_in_the_world():
    """Push 1 slid the whole object (no body still: the world is the root); push 2 turned
    the lid (body 2) on the still base (body 1, now the root). The base is free in the
    world, the hinge hangs from it, and the written model does not weld the base."""
    first = KinematicModel(
        bodies=(_hand_body(1), _hand_body(2, offset=0.1)),
        joints=(_hand_joint(-1, 1, "disconnected"), _hand_joint(1, 2, "rigid")),
        root=-1,
        frame="world",
    )
    second = KinematicModel(
        bodies=(_hand_body(1, static=True), _hand_body(2, offset=0.1)),
        joints=(_hand_joint(1, 2, "revolute"),),
        root=1,
        frame="world",
    )
    model = merge_kinematic_models(first, second)
    base = joint_of(model, 1)
    assert base.type == "disconnected" and base.parent == -1
    assert joint_of(model, 2).type == "revolute" and joint_of(model, 2).parent == 1
    assert not model.body(1).static
    assert "free in the world" in model.message
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from perception.object_model import link_name, object_model_sdf

    plant = MultibodyPlant(0.0)
    (instance,) = Parser(plant).AddModelsFromString(object_model_sdf(model), "sdf")
    plant.Finalize()
    assert plant.GetBodyByName(link_name(1), instance).is_floating_base_body()
    # Without the earlier evidence the still root is welded to the world.
    plant = MultibodyPlant(0.0)
    (instance,) = Parser(plant).AddModelsFromString(object_model_sdf(second), "sdf")
    plant.Finalize()
    assert not plant.GetBodyByName(link_name(1), instance).is_floating_base_body()


def test_unexplained_relative_motion_replaces_an_earlier_joint():
    """One straight slide of a free keyboard over the table looked prismatic; a later push
    moves it in a way no joint explains (disconnected, with evidence): the freedom wins. A
    disconnected result without evidence (all-zero confidences) keeps the joint."""
    prismatic = DiscoveredJoint(
        parent=0,
        child=1,
        type="prismatic",
        confidences=np.array([0.0, 0.9, 0.0, 0.1]),
        axis=np.array([1.0, 0.0, 0.0]),
    )
    bodies = (_hand_body(0, static=True), _hand_body(1, offset=0.3))
    first = KinematicModel(bodies=bodies, joints=(prismatic,), root=0, frame="world")
    later = dataclasses.replace(
        first,
        joints=(
            DiscoveredJoint(
                parent=0, child=1, type="disconnected", confidences=np.array([0, 0.2, 0.1, 0.7])
            ),
        ),
    )
    assert joint_of(merge_kinematic_models(first, later), 1).type == "disconnected"
    no_evidence = dataclasses.replace(
        later,
        joints=(DiscoveredJoint(parent=0, child=1, type="disconnected", confidences=np.zeros(4)),),
    )
    assert joint_of(merge_kinematic_models(first, no_evidence), 1).type == "prismatic"


def _revolute(parent, child, *, axis=(0.0, 0.0, 1.0), point=(0.1, 0.0, 0.0)):
    return DiscoveredJoint(
        parent=parent,
        child=child,
        type="revolute",
        confidences=np.array([0.0, 0.0, 0.95, 0.05]),
        axis=np.asarray(axis, float) / np.linalg.norm(axis),
        point=np.asarray(point, float),
        q_range=np.array([0.0, 0.2]),
    )


def _pair_model(joint, *, static_parent=0):
    return KinematicModel(
        bodies=(_hand_body(static_parent, static=True), _hand_body(1, offset=0.3)),
        joints=(joint,),
        root=static_parent,
        frame="world",
    )


def test_two_pushes_turning_a_body_about_different_pivots_make_it_free():
    """A free box pushed across the table turns about a nearly fixed pivot in each push
    (a revolute fit), but about another pivot in the next: no joint explains both."""
    from perception.kinematics import CONTRADICTED

    first = _pair_model(_revolute(0, 1, point=(0.10, 0.0, 0.0)))
    # The same hinge seen again (2 deg, 1 cm off): still one revolute joint.
    again = _pair_model(_revolute(0, 1, axis=(0.0, 0.035, 1.0), point=(0.11, 0.0, 0.0)))
    model = merge_kinematic_models(first, again)
    assert joint_of(model, 1).type == "revolute"
    # A pivot 12 cm away: disconnected, with the reason.
    moved = _pair_model(_revolute(0, 1, point=(0.22, 0.0, 0.0)))
    model = merge_kinematic_models(model, moved)
    free = joint_of(model, 1)
    assert free.type == "disconnected" and free.evidence.startswith(CONTRADICTED)
    assert "mm apart" in free.evidence and "body 1 is free" in model.message
    # It stays free: a later push that again looks like one hinge is one more such push,
    # also when the static background got another id (static parent 5).
    later = _pair_model(_revolute(5, 1, point=(0.1, 0.0, 0.0)), static_parent=5)
    later = dataclasses.replace(later, bodies=(*later.bodies, _hand_body(0, static=True)))
    model = merge_kinematic_models(model, later)
    assert joint_of(model, 1).type == "disconnected" and joint_of(model, 1).parent == 5
    # Axes 40 degrees apart contradict too (a body that tipped one way, then another).
    tilted = _pair_model(_revolute(0, 1, axis=(0.0, np.tan(np.radians(40)), 1.0)))
    assert joint_of(merge_kinematic_models(first, tilted), 1).type == "disconnected"
    # Thresholds come from the config.
    loose = merge_kinematic_models(first, moved, consistency_offset_m=0.2)
    assert joint_of(loose, 1).type == "revolute"
    with pytest.raises(ValueError, match="consistency_offset_m"):
        KinematicsConfig(consistency_offset_m=0.0)


def test_a_camera_frame_model_compares_only_axis_directions():
    """Monocular models are up to scale: the axis lines' distance means nothing there."""
    first = dataclasses.replace(
        _pair_model(_revolute(0, 1, point=(0.1, 0.0, 0.0))), frame="camera", scale_known=False
    )
    moved = dataclasses.replace(
        _pair_model(_revolute(0, 1, point=(0.4, 0.0, 0.0))), frame="camera", scale_known=False
    )
    assert joint_of(merge_kinematic_models(first, moved), 1).type == "revolute"


def test_fits_on_a_moving_parent_of_unknown_motion_are_not_compared():
    """The parent moved and no feature of it was seen in both interactions: its motion is
    unknown, so an axis that turned with it is no contradiction."""
    free = DiscoveredJoint(parent=0, child=2, type="disconnected", confidences=[0, 0, 0, 1.0])
    first = KinematicModel(
        bodies=(_hand_body(0, static=True), _hand_body(2, offset=0.6), _hand_body(1, offset=0.3)),
        joints=(free, _revolute(2, 1)),
        root=0,
        frame="world",
    )
    parent_now = dataclasses.replace(_hand_body(2, offset=0.6), feature_ids=np.arange(12) + 900)
    second = KinematicModel(
        bodies=(_hand_body(0, static=True), parent_now, _hand_body(1, offset=0.3)),
        joints=(free, _revolute(2, 1, axis=(0.0, 1.0, 0.2))),
        root=0,
        frame="world",
    )
    assert joint_of(merge_kinematic_models(first, second), 1).type == "revolute"


def _bent_chain(rng, num_frames=60, length=0.16):
    """Three flat links in a row on the table (0 still), hinged about z: link 1 turns
    -34 deg about the first joint while link 2, lagging, bends 31 deg back about the
    second, so that the end links' relative motion is only a small turn and a shift."""
    s = smooth(num_frames)
    z = np.array([0.0, 0.0, 1.0])
    origin = np.array([0.5, 0.0, 0.0])

    def link(x0):
        n = 80
        return (
            np.c_[rng.uniform(x0, x0 + length, n), rng.uniform(-0.04, 0.04, n), np.full(n, 0.01)]
            + origin
        )

    pts = {0: link(-length), 1: link(0.0), 2: link(length)}
    p0, p1 = origin, origin + [length, 0.0, 0.0]
    turn0 = np.radians(-34.0) * s
    turn1 = np.radians(31.0) * np.clip(1.2 * s - 0.1, 0.0, 1.0)
    X = {0: np.tile(np.eye(4), (num_frames, 1, 1))}
    X[1] = np.array([transform(rotation(z, a), p0 - rotation(z, a) @ p0) for a in turn0])
    X[2] = np.array(
        [X[1][t] @ transform(rotation(z, b), p1 - rotation(z, b) @ p1) for t, b in enumerate(turn1)]
    )
    bodies = []
    for b in (0, 1, 2):
        traj = np.einsum("tij,mj->mti", X[b][:, :3, :3], pts[b]) + X[b][:, :3, 3][None]
        noisy = traj + rng.normal(0.0, 0.001, traj.shape)
        bodies.append(
            BodyMotion(
                body=b,
                feature_rows=np.arange(len(pts[b])) + 1000 * b,
                points=noisy[:, 0],
                poses=body_poses(noisy),
                scale_known=True,
            )
        )
    return BodyMotions(
        bodies=tuple(bodies), t=np.arange(num_frames) / 30.0, mode="rgbd", X_WC=np.eye(4)
    )


def test_a_chain_bent_at_both_joints_hangs_each_link_from_the_one_it_touches():
    """The end links' relative motion fits a joint with full confidence too (measured:
    prismatic 1.0 here, revolute 1.0 on the planar chain task's seed 1); without the
    touch rule the tree hung link 2 from link 0 and the second joint read 5.6 of 31 deg."""
    motions = _bent_chain(np.random.default_rng(0))
    model = estimate_kinematic_structure(motions)
    edges = {(j.parent, j.child): j for j in model.joints}
    assert set(edges) == {(0, 1), (1, 2)}, edges
    assert edges[(0, 1)].type == edges[(1, 2)].type == "revolute"
    np.testing.assert_allclose(np.degrees(edges[(1, 2)].q_range), [0.0, 31.0], atol=1.0)
    np.testing.assert_allclose(edges[(1, 2)].point[:2], [0.66, 0.0], atol=0.005)
    off = estimate_kinematic_structure(motions, config=KinematicsConfig(touch_distance_m=0.0))
    assert {(j.parent, j.child) for j in off.joints} != {(0, 1), (1, 2)}
    with pytest.raises(ValueError, match="touch_distance_m"):
        KinematicsConfig(touch_distance_m=-0.01)


def test_a_pair_apart_or_hinged_far_from_its_bodies_weighs_less_in_the_tree():
    """Planar chain task, seeds 1 and 5: the end links' relative motion fitted a revolute
    joint (confidence 1.0) about an axis 0.12-0.37 m from both, while a few mislabelled
    features put their point sets within 1 cm of each other."""
    from types import SimpleNamespace

    from perception.kinematics import _tree_weight

    config = KinematicsConfig()
    rng = np.random.default_rng(0)
    a = np.c_[rng.uniform(0.32, 0.48, 50), rng.uniform(-0.05, 0.05, 50), np.zeros(50)]
    b = a + [0.17, 0.0, 0.0]  # touching (1 cm apart)
    c = a + [0.40, 0.0, 0.0]  # 24 cm apart
    z = np.array([0.0, 0.0, 1.0])
    hinge = SimpleNamespace(
        type="revolute", confidences=np.array([0, 0, 1.0, 0]), point=np.array([0.49, 0, 0]), axis=z
    )
    far = SimpleNamespace(
        type="revolute",
        confidences=np.array([0, 0, 1.0, 0]),
        point=np.array([0.2, -0.35, 0]),
        axis=z,
    )
    slide = SimpleNamespace(
        type="prismatic", confidences=np.array([0, 1.0, 0, 0]), point=np.full(3, np.nan), axis=z
    )
    assert _tree_weight(hinge, a, b, config) == pytest.approx(1.0)
    assert _tree_weight(slide, a, b, config) == pytest.approx(1.0)
    assert _tree_weight(far, a, b, config) == pytest.approx(1.0 - config.static_parent_window)
    assert _tree_weight(slide, a, c, config) == pytest.approx(1.0 - config.static_parent_window)
    # Off: the confidence alone.
    off = KinematicsConfig(touch_distance_m=0.0)
    assert _tree_weight(far, a, c, off) == pytest.approx(1.0)
