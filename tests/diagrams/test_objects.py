"""Tests of the object catalog (diagrams/objects): loading, ground truth, rendering, errors."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box as BoxShape
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    AddMultibodyPlantSceneGraph,
    CoulombFriction,
    ExternallyAppliedSpatialForce,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from diagrams.objects import (
    TEXTURE_NAMES,
    CatalogObject,
    ObjectGroundTruth,
    compute_ground_truth,
    get_object,
    make_textures,
    object_names,
    texture_path,
)
from diagrams.objects.planar import (
    THESIS_CHAINS,
    _chain_layout,
    _outside_chain_area,
    _rectangles_overlap,
)
from diagrams.objects.preview import default_camera_pose, render_object
from diagrams.objects.textures import PALETTES, generate_texture

MODELS = Path(__file__).resolve().parents[2] / "diagrams" / "models"

#: name -> expected Counter of joint types (floating joints of free bodies are
#: "disconnected", welds to the world or between bodies "rigid").
EXPECTED_JOINTS = {
    "scissors": {"revolute": 1, "disconnected": 1},
    "shears": {"revolute": 1, "disconnected": 1},
    "pliers": {"revolute": 1, "disconnected": 1},
    "stapler": {"revolute": 1, "disconnected": 1},
    "stapler_upright": {"revolute": 1, "disconnected": 1},
    "wooden_toy": {"revolute": 2, "prismatic": 1, "disconnected": 1},
    "planar_chain": {"prismatic": 4, "revolute": 3, "disconnected": 1},
    "chain_PRPRPRP": {"prismatic": 4, "revolute": 3, "disconnected": 1},
    "chain_RPRPRPR": {"prismatic": 3, "revolute": 4, "disconnected": 1},
    "chain_RRRRRRRR": {"revolute": 8, "disconnected": 1},
    "chain_RRPRPRRPR": {"prismatic": 3, "revolute": 6, "disconnected": 1},
    "box_with_flap": {"revolute": 1, "disconnected": 1, "rigid": 1},
    "office_door": {"revolute": 1, "rigid": 1},
    "refrigerator": {"revolute": 1, "rigid": 3},
    "laptop": {"revolute": 1, "disconnected": 1, "rigid": 1},
    "cupboard": {"prismatic": 1, "rigid": 3},
    "shelf_on_wheels": {"rigid": 1, "disconnected": 1},
    "toy_train": {"revolute": 1, "disconnected": 1, "rigid": 3},
    "tricycle": {"revolute": 1, "disconnected": 1},
    "elevator": {"prismatic": 2, "rigid": 1},
    "drawers": {"prismatic": 2, "disconnected": 1},
}


def _load(obj: CatalogObject, **kwargs):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    instances = obj.add_to_plant(plant, **kwargs)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    return diagram, plant, scene_graph, instances, context


@pytest.fixture(scope="module")
def loaded():
    """Every catalog object loaded once into its own finalized plant."""
    cache = {}

    def get(name):
        if name not in cache:
            obj = get_object(name)
            cache[name] = (obj, *_load(obj))
        return cache[name]

    return get


def test_catalog_lists_every_thesis_object():
    assert set(object_names()) == set(EXPECTED_JOINTS)
    assert object_names() == sorted(object_names())


@pytest.mark.parametrize("name", sorted(EXPECTED_JOINTS))
def test_ground_truth_structure(name, loaded):
    obj, _, plant, _, instances, context = loaded(name)
    gt = obj.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    assert isinstance(gt, ObjectGroundTruth)
    assert Counter(j.type for j in gt.joints) == Counter(EXPECTED_JOINTS[name])
    names = [b.name for b in gt.bodies]
    assert len(names) == len(set(names)), "body names must be unique within an object"
    for joint in gt.joints:
        assert joint.parent in names + ["world"] and joint.child in names
        if joint.type in ("revolute", "prismatic"):
            assert np.linalg.norm(joint.axis_W) == pytest.approx(1.0, abs=1e-12)
            assert np.all(np.isfinite(joint.point_W))
            assert joint.lower <= joint.q <= joint.upper
            assert joint.lower < joint.upper
        else:
            assert np.all(np.isnan(joint.axis_W))
    for body in gt.bodies:
        assert not body.X_WB.flags.writeable
        assert gt.body_for_label(body.body_index) is body
    # Movable bodies are exactly those not welded to the world, and every one
    # of them is light enough for a 15 N push against friction (mu 0.5).
    movable = gt.movable_bodies()
    assert movable, "every catalog object has something to move"
    mass = sum(
        plant.GetBodyByName(b.name, plant.GetModelInstanceByName(b.model)).default_mass()
        for b in movable
    )
    assert mass * 9.81 * 0.5 < 15.0
    # The default pose is on the table; every movable body's centre of mass
    # lies in front of the arm and within its reach for a downward push.
    p = obj.default_pose.translation()
    assert p[2] == pytest.approx(0.0)
    for b in movable:
        com_B = plant.GetBodyByName(b.name, plant.GetModelInstanceByName(b.model)).default_com()
        p_WC = b.X_WB[:3, :3] @ com_B + b.X_WB[:3, 3]
        assert 0.25 < np.hypot(p_WC[0], p_WC[1]) < 0.85, f"{b.name} at {p_WC}"
        assert p_WC[0] > 0.2


@pytest.mark.parametrize("name, axis_z", [("stapler", 1.0), ("stapler_upright", 0.0)])
def test_stapler_opens_in_the_table_plane_or_upward(name, axis_z, loaded):
    """The stapler lies on its side like the thesis's planar tools (a vertical hinge at
    its back end, the arm beside the base); the upright one opens upward."""
    obj, _, plant, _, instances, context = loaded(name)
    gt = obj.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    hinge = gt.joint("stapler_hinge")
    assert abs(hinge.axis_W[2]) == pytest.approx(axis_z, abs=1e-9)
    assert hinge.q == 0.0 and hinge.lower == pytest.approx(-math.radians(15))
    base, arm = gt.body("stapler_base"), gt.body("stapler_arm")
    assert not base.fixed_to_world and not arm.fixed_to_world
    # The hinge is at the back end (model x = -length/2).
    assert hinge.point_W[0] == pytest.approx(obj.default_pose.translation()[0] - 0.15)
    if axis_z:
        # Both bodies stand on the table, side by side, and the arm is opened 15 degrees.
        assert base.X_WB[2, 3] == pytest.approx(0.0) and arm.X_WB[2, 3] == pytest.approx(0.0)
        yaw = math.degrees(math.atan2(arm.X_WB[1, 0], arm.X_WB[0, 0]))
        assert yaw == pytest.approx(15.0)


def _set_position(plant, context, joint, value):
    q = plant.GetPositions(context)
    q[joint.position_start()] = value
    plant.SetPositions(context, q)


def _rotation_about(axis, angle):
    k = np.asarray(axis, float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


@pytest.mark.parametrize("name", sorted(EXPECTED_JOINTS))
def test_moving_a_joint_moves_its_child_about_the_true_axis(name, loaded):
    obj, _, plant, _, instances, _ = loaded(name)
    context = plant.CreateDefaultContext()
    before = obj.ground_truth(plant, context, instances)
    for joint_gt in before.joints:
        if joint_gt.type not in ("revolute", "prismatic"):
            continue
        delta = 0.2 if joint_gt.type == "revolute" else 0.02
        if joint_gt.q + delta > joint_gt.upper:
            delta = -delta
        instance = plant.GetModelInstanceByName(before.body(joint_gt.child).model)
        joint = plant.GetJointByName(joint_gt.name, instance)
        q0 = joint.GetOnePosition(context)
        _set_position(plant, context, joint, q0 + delta)
        after = obj.ground_truth(plant, context, instances)
        _set_position(plant, context, joint, q0)
        parent_before = before.body(joint_gt.parent).X_WB
        np.testing.assert_allclose(after.body(joint_gt.parent).X_WB, parent_before, atol=1e-12)
        X0 = before.body(joint_gt.child).X_WB
        X1 = after.body(joint_gt.child).X_WB
        assert not np.allclose(X0, X1)
        assert after.joint(joint_gt.name).q == pytest.approx(q0 + delta)
        if joint_gt.type == "revolute":
            R = _rotation_about(joint_gt.axis_W, delta)
            np.testing.assert_allclose(X1[:3, :3], R @ X0[:3, :3], atol=1e-9)
            c = joint_gt.point_W
            np.testing.assert_allclose(X1[:3, 3] - c, R @ (X0[:3, 3] - c), atol=1e-9)
        else:
            np.testing.assert_allclose(X1[:3, :3], X0[:3, :3], atol=1e-12)
            np.testing.assert_allclose(X1[:3, 3], X0[:3, 3] + delta * joint_gt.axis_W, atol=1e-9)


@pytest.mark.parametrize("name", sorted(EXPECTED_JOINTS))
def test_bodies_of_an_object_do_not_interpenetrate(name, loaded):
    obj, diagram, plant, scene_graph, instances, context = loaded(name)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    for pair in query.ComputePointPairPenetration():
        a = plant.GetBodyFromFrameId(inspector.GetFrameId(pair.id_A)).name()
        b = plant.GetBodyFromFrameId(inspector.GetFrameId(pair.id_B)).name()
        assert pair.depth < 2e-3, f"{a} and {b} overlap by {pair.depth * 1000:.1f} mm"


@pytest.mark.parametrize("name", ["refrigerator", "cupboard", "drawers"])
def test_the_fingertip_fits_behind_every_handle(name, loaded):
    obj, _, plant, scene_graph, instances, context = loaded(name)
    assert obj.hook_points
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    gt = obj.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    for handle, (body_name, p_BH) in obj.hook_points.items():
        p_WH = RigidTransform(gt.body(body_name).X_WB) @ np.asarray(p_BH)
        distances = query.ComputeSignedDistanceToPoint(p_WH, 0.1)
        nearest = min(d.distance for d in distances)
        # A 15 mm fingertip sphere centred there clears the handle and the face...
        assert nearest > 0.015 + 0.003, f"{handle}: nearest geometry {nearest * 1000:.1f} mm"
        # ...and the handle is right there to pull on.
        assert nearest < 0.03, f"{handle}: nothing to hook within {nearest * 1000:.1f} mm"
        # Pulling toward the camera (-y) hits the handle bar within 4 cm.
        p_ahead = p_WH + np.array([0.0, -0.025, 0.0])
        assert min(d.distance for d in query.ComputeSignedDistanceToPoint(p_ahead, 0.1)) < 0.015


def test_rectangle_overlap_by_separating_axes():
    L, w = 0.2, 0.1
    origin = (np.zeros(2), 0.0)
    assert _rectangles_overlap(origin, origin, L, w)
    assert _rectangles_overlap(origin, (np.array([0.0, 0.0]), math.pi / 2), L, w)
    assert not _rectangles_overlap(origin, (np.array([0.0, 0.1]), 0.0), L, w)  # edges touch
    assert _rectangles_overlap(origin, (np.array([0.0, 0.099]), 0.0), L, w)
    # Axis-aligned bounding boxes would overlap here; the rotated rectangles do not.
    assert not _rectangles_overlap(origin, (np.array([0.2, 0.12]), math.pi / 4), L, w)
    assert _rectangles_overlap(origin, (np.array([0.17, 0.1]), math.pi / 4), L, w)


@pytest.mark.parametrize("seed", range(6))
def test_chain_layout_keeps_links_apart(seed):
    rng = np.random.default_rng(seed)
    spec = "".join(rng.choice(["R", "P"], size=int(rng.integers(2, 11))))
    _check_layout(spec, in_area=False)


@pytest.mark.parametrize("spec", THESIS_CHAINS)
def test_thesis_chains_lie_apart_and_in_the_area(spec):
    _check_layout(spec, in_area=True)


def _check_layout(spec, *, in_area):
    L, w, start = 0.22, 0.1, np.array([0.32, -0.28])
    layout = _chain_layout(
        spec, link_length=L, link_width=w, max_turn=math.pi / 2, start_W=tuple(start)
    )
    assert len(layout) == len(spec) + 1
    rects = [(p + L / 2 * np.array([math.cos(h), math.sin(h)]), h) for p, h in layout]
    for i in range(len(rects)):
        if in_area:
            assert _outside_chain_area(rects[i][0] + start) < 0.05, (spec, i)
        for j in range(i + 2, len(rects)):
            assert not _rectangles_overlap(rects[i], rects[j], L, w), (spec, i, j)
    for i, kind in enumerate(spec):
        if kind == "P":
            assert layout[i + 1][1] == layout[i][1], "a prismatic joint goes straight"


def test_scene_distractors_and_welds():
    _, plant, _, instances, context = _load(get_object("cupboard"))
    gt = get_object("cupboard").ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    fixed = {b.name for b in gt.bodies if b.fixed_to_world}
    assert fixed == {"cupboard_cabinet", "cupboard_left_door", "cupboard_picture_cube"}
    assert [b.name for b in gt.movable_bodies()] == ["cupboard_right_door"]
    slide = gt.joint("cupboard_slide")
    np.testing.assert_allclose(slide.axis_W, [-1, 0, 0], atol=1e-12)
    assert slide.upper == pytest.approx(0.15)
    longer = get_object("cupboard", slide_travel=0.175)
    _, plant, _, instances, context = _load(longer)
    gt = longer.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    assert gt.joint("cupboard_slide").upper == pytest.approx(0.175)
    for bad in (0.0, 0.2, "far"):
        with pytest.raises(ValueError, match="slide_travel"):
            get_object("cupboard", slide_travel=bad)
    # The shelf's two parts are welded to each other, not to the world.
    _, plant, _, instances, context = _load(get_object("shelf_on_wheels"))
    gt = get_object("shelf_on_wheels").ground_truth(
        plant, plant.GetMyContextFromRoot(context), instances
    )
    assert gt.joint("shelf_weld").type == "rigid"
    assert not any(b.fixed_to_world for b in gt.bodies)


def test_weld_chains_count_as_fixed_to_world():
    plant = MultibodyPlant(0.0)
    inertia = SpatialInertia(1.0, np.zeros(3), UnitInertia.SolidCube(0.1))
    a = plant.AddRigidBody("a", inertia)
    b = plant.AddRigidBody("b", inertia)
    plant.AddRigidBody("c", inertia)
    plant.WeldFrames(plant.world_frame(), a.body_frame(), RigidTransform([1, 0, 0]))
    plant.WeldFrames(a.body_frame(), b.body_frame(), RigidTransform([0, 1, 0]))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    gt = compute_ground_truth("test", plant, context, [a.model_instance()])
    fixed = {body.name: body.fixed_to_world for body in gt.bodies}
    assert fixed == {"a": True, "b": True, "c": False}
    np.testing.assert_allclose(gt.body("b").X_WB[:3, 3], [1, 1, 0])
    assert gt.joint("c").type == "disconnected" and gt.joint("c").parent == "world"


def test_ground_truth_needs_a_finalized_plant():
    plant = MultibodyPlant(0.0)
    instances = get_object("scissors").add_to_plant(plant)
    with pytest.raises(ValueError, match="finalized"):
        get_object("scissors").ground_truth(plant, None, instances)


def test_add_to_plant_pose_and_name():
    obj = get_object("scissors")
    X_WO = RigidTransform(RotationMatrix.MakeZRotation(0.5), [0.5, 0.1, 0.0])
    _, plant, _, instances, context = _load(obj, X_WO=X_WO, model_name="my_scissors")
    assert plant.GetModelInstanceName(instances[0]) == "my_scissors"
    gt = obj.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    # Link a lies turned by half the opening in the model frame.
    X_WA = X_WO @ RigidTransform(RotationMatrix.MakeZRotation(obj.params["opening"] / 2))
    np.testing.assert_allclose(gt.body("scissors_link_a").X_WB, X_WA.GetAsMatrix4(), atol=1e-12)
    # Two copies can share a plant under different names; a taken name is refused.
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
    obj.add_to_plant(plant, model_name="one")
    obj.add_to_plant(plant, model_name="two")
    with pytest.raises(ValueError, match="already has a model"):
        obj.add_to_plant(plant, model_name="one")
    with pytest.raises(ValueError, match="model_name"):
        obj.add_to_plant(plant, model_name="bad name")


def test_parameters_change_the_geometry():
    small = get_object("planar_chain", spec="RPR", link_length=0.15)
    _, plant, _, instances, context = _load(small)
    gt = small.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    assert [j.type for j in gt.joints if j.type != "disconnected"] == [
        "revolute",
        "prismatic",
        "revolute",
    ]
    assert small.name == "chain_RPR"
    fixed = get_object("planar_chain", spec="RR", first_fixed=True)
    _, plant, _, instances, context = _load(fixed)
    gt = fixed.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    assert gt.body("link_0").fixed_to_world and len(gt.movable_bodies()) == 2
    laptop = get_object("laptop", screen_open=0.5)
    _, plant, _, instances, context = _load(laptop)
    gt = laptop.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    assert gt.joint("laptop_hinge").q == pytest.approx(0.5)


def test_unknown_name_and_bad_parameters_raise():
    with pytest.raises(ValueError, match="unknown object 'teapot'.*scissors"):
        get_object("teapot")
    with pytest.raises(ValueError, match="no parameter"):
        get_object("scissors", colour="red")
    with pytest.raises(ValueError, match="length"):
        get_object("scissors", length=-0.1)
    with pytest.raises(ValueError, match="spec"):
        get_object("planar_chain", spec="RXR")


def test_user_model_files(tmp_path):
    sdf = get_object(MODELS / "objects" / "hinged_lid.sdf")  # a Path works too
    _, plant, _, instances, context = _load(sdf)
    gt = sdf.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    assert Counter(j.type for j in gt.joints) == Counter({"revolute": 1, "disconnected": 1})
    urdf = get_object(str(MODELS / "objects" / "sliding_block.urdf"))
    X_WO = RigidTransform([0.0, 0.2, 0.0])
    for kwargs in ({}, {"X_WO": X_WO, "model_name": "moved"}):
        _, plant, _, instances, context = _load(urdf, **kwargs)
        gt = urdf.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
        assert gt.body("rail").fixed_to_world and not gt.body("block").fixed_to_world
        expected_y = 0.2 if kwargs else 0.0
        np.testing.assert_allclose(gt.body("block").X_WB[:3, 3], [0.6, expected_y, 0.0])
        np.testing.assert_allclose(gt.joint("block_slide").axis_W, [1, 0, 0])
    _, plant, _, instances, context = _load(sdf, X_WO=X_WO, model_name="lid2")
    gt = sdf.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    np.testing.assert_allclose(gt.body("lid_box").X_WB[:3, 3], [0.0, 0.2, 0.04])
    assert plant.GetModelInstanceName(instances[0]) == "lid2"


def test_bad_files_raise_with_the_file_and_the_parser_message(tmp_path):
    missing = tmp_path / "missing.sdf"
    with pytest.raises(ValueError, match="missing.sdf.*does not exist"):
        get_object(str(missing))
    broken = tmp_path / "broken.sdf"
    broken.write_text("<sdf version='1.9'><model name='m'><link name='a'></model></sdf>")
    with pytest.raises(ValueError, match="broken.sdf") as info:
        get_object(str(broken))
    assert len(str(info.value)) > len(str(broken)) + 30, "the parser's message is carried"
    wrong = tmp_path / "model.txt"
    wrong.write_text("hello")
    with pytest.raises(ValueError, match="expected a .sdf or .urdf"):
        get_object(str(wrong))


def test_no_model_refers_to_anything_that_downloads():
    for name in object_names():
        for _, text in get_object(name).model_texts():
            assert "drake_models" not in text and "http" not in text.replace(
                "http://drake.mit.edu", ""
            )
    for path in (MODELS / "objects").iterdir():
        assert "drake_models" not in path.read_text()


def test_textures_are_committed_small_and_reproducible():
    total = 0
    for name in TEXTURE_NAMES:
        path = texture_path(name)
        image = cv2.imread(str(path))
        assert image.shape == (256, 256, 3)
        total += path.stat().st_size
        # Rich in corners: plenty of goodFeaturesToTrack corners on the texture itself.
        corners = cv2.goodFeaturesToTrack(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), 1000, 0.01, 5)
        assert len(corners) > 80
    assert total < 3e6
    first = generate_texture(PALETTES["red"], rng=np.random.default_rng(7))
    second = generate_texture(PALETTES["red"], rng=np.random.default_rng(7))
    np.testing.assert_array_equal(first, second)
    assert not np.array_equal(
        first, generate_texture(PALETTES["red"], rng=np.random.default_rng(8))
    )


def test_committed_textures_are_what_the_script_writes(tmp_path):
    make_textures.main(["--out", str(tmp_path)])
    for name in TEXTURE_NAMES:
        written = cv2.imread(str(tmp_path / f"{name}.png"))
        np.testing.assert_array_equal(written, cv2.imread(str(texture_path(name))))
    with pytest.raises(ValueError, match="unknown texture"):
        texture_path("plaid")


def test_default_camera_pose_looks_at_the_workspace():
    X_WC = default_camera_pose()
    np.testing.assert_allclose(X_WC.translation(), [0.6, -0.8, 0.75])
    R = X_WC.rotation().matrix()
    forward = np.array([0.0, 0.8, -0.7]) / np.linalg.norm([0.0, 0.8, -0.7])
    np.testing.assert_allclose(R[:, 2], forward, atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [1, 0, 0], atol=1e-12)
    assert R[2, 1] < 0, "camera +y (image down) points down in the world"


#: One object of each family renders in the default run; all of them with -m slow.
RENDER_SAMPLE = ("scissors", "stapler", "wooden_toy", "chain_RPRPRPR", "drawers", "tricycle")


def _check_render(name):
    view = render_object(get_object(name), width=160, height=120)
    gray = cv2.cvtColor(view.rgb, cv2.COLOR_RGB2GRAY)
    for body in view.ground_truth.movable_bodies():
        mask = view.ground_truth.body_mask(view.label, body.name)
        assert mask.sum() >= 20, f"{body.name} shows on {mask.sum()} pixels"
        assert gray[mask].std() > 15, f"{body.name} looks untextured"
        assert np.all(np.isfinite(view.depth[mask]))
        assert np.all((view.depth[mask] > 0.3) & (view.depth[mask] < 2.0))


@pytest.mark.parametrize("name", RENDER_SAMPLE)
def test_render_shows_every_movable_body_textured(name):
    _check_render(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(set(EXPECTED_JOINTS) - set(RENDER_SAMPLE)))
def test_render_shows_every_movable_body_textured_all(name):
    _check_render(name)


def test_render_follows_the_joint_position():
    closed = render_object(get_object("drawers"), width=160, height=120, depth=False)
    opened = render_object(
        get_object("drawers"),
        width=160,
        height=120,
        positions={"drawer_top_slide": 0.12},
        depth=False,
    )
    name = "drawer_top"
    grown = opened.ground_truth.body_mask(opened.label, name).sum()
    assert grown > closed.ground_truth.body_mask(closed.label, name).sum()
    with pytest.raises(ValueError, match="positions"):
        render_object(get_object("drawers"), width=160, height=120, positions={"nope": 1.0})


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED_JOINTS))
def test_objects_rest_on_the_table(name):
    """Half a second of simulation on a table: nothing falls through or flies off."""

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    assert isinstance(scene_graph, SceneGraph)
    plant.RegisterCollisionGeometry(
        plant.world_body(),
        RigidTransform([0.6, 0, -0.025]),
        BoxShape(1.5, 1.5, 0.05),
        "table",
        CoulombFriction(0.5, 0.4),
    )
    obj = get_object(name)
    instances = obj.add_to_plant(plant)
    plant.Finalize()
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = plant.GetMyContextFromRoot(simulator.get_context())
    before = obj.ground_truth(plant, context, instances)
    simulator.AdvanceTo(0.5)
    after = obj.ground_truth(plant, context, instances)
    for b0 in before.bodies:
        p0, p1 = b0.X_WB[:3, 3], after.body(b0.name).X_WB[:3, 3]
        assert np.linalg.norm(p1 - p0) < 0.03, f"{b0.name} moved {p1 - p0}"
        R = b0.X_WB[:3, :3].T @ after.body(b0.name).X_WB[:3, :3]
        angle = math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1))
        assert angle < math.radians(5), f"{b0.name} turned {math.degrees(angle):.1f} degrees"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED_JOINTS))
def test_a_15_newton_push_moves_every_joint(name, loaded):
    """A 15 N force on each joint's child, along its motion, moves it within 0.3 s."""
    obj, _, plant, _, instances, context = loaded(name)
    gt = obj.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    for joint in gt.joints:
        if joint.type in ("revolute", "prismatic", "disconnected"):
            _check_push(name, joint.name)


def _check_push(name, joint_name):

    builder = DiagramBuilder()
    config = MultibodyPlantConfig(time_step=0.002, discrete_contact_approximation="sap")

    plant, _ = AddMultibodyPlant(config, builder)
    plant.RegisterCollisionGeometry(
        plant.world_body(),
        RigidTransform([0.6, 0, -0.025]),
        BoxShape(1.5, 1.5, 0.05),
        "table",
        CoulombFriction(0.5, 0.4),
    )
    obj = get_object(name)
    instances = obj.add_to_plant(plant)
    plant.Finalize()
    gt0 = obj.ground_truth(plant, plant.CreateDefaultContext(), instances)
    joint = gt0.joint(joint_name)
    child = gt0.body(joint.child)
    body = plant.GetBodyByName(child.name, plant.GetModelInstanceByName(child.model))
    com_B = body.default_com()
    X_WB = RigidTransform(child.X_WB)
    p_WQ = X_WB @ com_B
    if joint.type == "prismatic":
        direction = joint.axis_W * (-1.0 if joint.q > joint.upper - 0.01 else 1.0)
    elif joint.type == "revolute":
        r = p_WQ - joint.point_W
        r -= (r @ joint.axis_W) * joint.axis_W
        if np.linalg.norm(r) < 0.02:  # e.g. a wheel: push on its rim instead
            e = np.eye(3)[0] if abs(joint.axis_W[0]) < 0.9 else np.eye(3)[1]
            r = e - (e @ joint.axis_W) * joint.axis_W
            r = 0.07 * r / np.linalg.norm(r)
            p_WQ = joint.point_W + r
        direction = np.cross(joint.axis_W, r)
        direction *= -1.0 if joint.q > joint.upper - 0.05 else 1.0
    else:
        direction = np.array([1.0, 0.0, 0.0])
    direction = direction / np.linalg.norm(direction)
    force = ExternallyAppliedSpatialForce()
    force.body_index = body.index()
    force.p_BoBq_B = X_WB.inverse() @ p_WQ
    force.F_Bq_W = SpatialForce(np.zeros(3), 15.0 * direction)

    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make([force])))
    builder.Connect(source.get_output_port(), plant.get_applied_spatial_force_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.3)
    context = plant.GetMyContextFromRoot(simulator.get_context())
    gt1 = obj.ground_truth(plant, context, instances)
    X0, X1 = child.X_WB, gt1.body(child.name).X_WB
    moved = np.linalg.norm(X1[:3, 3] - X0[:3, 3])
    turned = math.acos(np.clip((np.trace(X0[:3, :3].T @ X1[:3, :3]) - 1) / 2, -1, 1))
    assert moved > 0.005 or turned > 0.02, f"{child.name} moved {moved} m, turned {turned} rad"
    if joint.type != "disconnected" and gt0.body(joint.parent).fixed_to_world:
        # On a static parent the push must work the joint itself.
        dq = abs(gt1.joint(joint_name).q - joint.q)
        assert dq > (0.02 if joint.type == "revolute" else 0.005), f"{joint_name} moved {dq}"


@pytest.mark.parametrize("name", ["refrigerator", "drawers"])
def test_the_pull_primitive_hooks_the_handle_toward_the_arm(name):
    from diagrams.demo import link_points_W
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
    from diagrams.station import MakeStation
    from planning.push_primitives import PushPrimitiveConfig, push_primitive

    station = MakeStation(
        Scenario(objects=[ObjectPlacement(name=name)], camera=CameraConfig(width=16, height=12))
    )
    obj, instances = station.objects[name]
    context = station.plant.CreateDefaultContext()
    gt = obj.ground_truth(station.plant, context, instances)
    config = PushPrimitiveConfig()
    for handle, (body_name, p_BH) in obj.hook_points.items():
        p_WH = RigidTransform(gt.body(body_name).X_WB) @ np.asarray(p_BH)
        points = link_points_W(station, context, body_name)
        command = push_primitive(points, "pull_minor", config=config)
        d = command.direction_W
        # The pull opens the door or drawer (toward -y, the way it opens, and the arm) ...
        assert d[1] < -0.9, f"{handle}: pull direction {d}"
        # ... from behind the handle: the fingertip's pre-push point is in the hook gap.
        pre = command.contact_point_W - (config.fingertip_radius + config.pre_push_offset) * d
        assert np.linalg.norm(pre - p_WH) < 0.015, f"{handle}: {pre} vs {p_WH}"


def test_a_part_can_carry_its_own_friction():
    from diagrams.objects.sdf_builder import Box, Friction, LinkSpec, model_sdf

    own = Box(size=(0.1, 0.1, 0.1), friction=Friction(mu_static=0.15, mu_dynamic=0.125))
    plain = Box(size=(0.1, 0.1, 0.1), X_LG=RigidTransform([0.2, 0, 0]))
    text = model_sdf(
        model_name="m",
        X_WO=RigidTransform(),
        links=[LinkSpec(name="b", parts=(own, plain))],
        mu_static=0.5,
        mu_dynamic=0.4,
    )
    plant = MultibodyPlant(0.002)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    Parser(plant).AddModelsFromString(text, "sdf")
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    body = plant.GetBodyByName("b")
    found = {}
    for gid in plant.GetCollisionGeometriesForBody(body):
        mu = inspector.GetProximityProperties(gid).GetProperty("material", "coulomb_friction")
        name = inspector.GetName(gid).split("::")[-1]
        found[name] = (mu.static_friction(), mu.dynamic_friction())
    assert found == {"collision_0": (0.15, 0.125), "collision_1": (0.5, 0.4)}
    with pytest.raises(ValueError, match="mu_dynamic"):
        Friction(mu_static=0.1, mu_dynamic=0.2)


@pytest.mark.parametrize("glides, frame_mu", [(None, 0.4), (0.125, 0.125)])
def test_the_drawers_cabinet_can_stand_on_low_friction_glides(glides, frame_mu):
    """The cabinet box's friction is the glides' (see ``drawers``); the drawers keep theirs."""
    obj = get_object("drawers", glide_friction=glides)
    plant = MultibodyPlant(0.002)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    obj.add_to_plant(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()

    def dynamic_mu(body_name):
        body = plant.GetBodyByName(body_name)
        return {
            inspector.GetProximityProperties(gid)
            .GetProperty("material", "coulomb_friction")
            .dynamic_friction()
            for gid in plant.GetCollisionGeometriesForBody(body)
        }

    assert dynamic_mu("drawers_frame") == {frame_mu}
    assert dynamic_mu("drawer_top") == {0.4}
    assert get_object("drawers", glide_friction=0.3).params["glide_friction"] == 0.3
    with pytest.raises(ValueError, match="glide_friction"):
        get_object("drawers", glide_friction=0.0)


def _one_primitive(name: str, params: dict, link: str, action: str):
    """One push primitive (15 N cap) on a link of a catalog object in the station, aimed
    with the ground truth, as benchmarks/push_primitives.py does: (command, outcome)."""
    from benchmarks.push_primitives import READY_Q_DEG
    from diagrams.demo import build_push_diagram, execute_push, link_points_W, object_points_W
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
    from planning.push_primitives import PushPrimitiveConfig, push_primitive

    scenario = Scenario(
        objects=[ObjectPlacement(name=name, params=params)],
        camera=CameraConfig(width=16, height=12, fps=1.0),
        arm_q0_deg=list(READY_Q_DEG),
    )
    pd = build_push_diagram(scenario)
    points = link_points_W(pd.station, pd.plant_context, link)
    command = push_primitive(points, action, config=PushPrimitiveConfig(max_force=15.0))
    cloud = object_points_W(pd.station, pd.plant_context, name)
    return command, execute_push(pd, command, timeout=20.0, object_points=cloud)


@pytest.mark.slow
def test_pushing_the_closed_drawer_slides_the_cabinet_within_the_force_cap():
    """On glides (``glide_friction=0.125``), the push into the closed top drawer slides the
    whole cabinet within 1.1 x the cap.

    With the catalog's friction on the cabinet (0.44 combined with the table) the SAP
    gliding made the cabinet hop off the table every step or two and the landings peaked
    at 21.4 N for the 15 N cap (benchmarks/results/push_primitives.md).
    """
    command, outcome = _one_primitive(
        "drawers", {"glide_friction": 0.125}, "drawer_top", "push_minor"
    )
    unit, slid = outcome.displacements["drawers"]["drawers_frame"]
    assert unit == "mm" and slid > 20.0, outcome.displacements
    assert outcome.peak_force <= 1.1 * command.max_force, outcome.peak_force


@pytest.mark.parametrize(
    "name, on_top",
    [("chain_PRPRPRP", 4), ("chain_RPRPRPR", 3), ("chain_RRPRPRRPR", 2), ("wooden_toy", 1)],
)
def test_prismatic_children_of_the_chains_lie_above_their_parents(name, on_top, loaded):
    """As many prismatic children as the two layers allow are on the upper one (see
    ``_chain_top_parity``): on the lower one their end faces lie under the neighbours."""
    obj, _, plant, _, instances, context = loaded(name)
    gt = obj.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    above = [
        gt.body(j.child).X_WB[2, 3] > gt.body(j.parent).X_WB[2, 3] + 1e-6
        for j in gt.joints
        if j.type == "prismatic"
    ]
    assert sum(above) == on_top, above


@pytest.mark.parametrize("name", [f"chain_{s}" for s in THESIS_CHAINS] + ["wooden_toy"])
def test_the_first_link_of_a_chain_rests_on_the_table(name, loaded):
    """It has one joint; on the upper layer a foot carries its free end."""
    obj, _, plant, scene_graph, instances, context = loaded(name)
    gt = obj.ground_truth(plant, plant.GetMyContextFromRoot(context), instances)
    inspector = scene_graph.model_inspector()
    first = next(b.name for b in gt.bodies if b.name.endswith("link_0"))
    X_WB = RigidTransform(gt.body(first).X_WB)
    lowest = min(
        (X_WB @ inspector.GetPoseInFrame(gid)).translation()[2]
        - inspector.GetShape(gid).height() / 2
        for gid in plant.GetCollisionGeometriesForBody(plant.GetBodyByName(first))
    )
    assert abs(lowest) < 1e-6, (first, lowest)


def test_the_chain_layer_choice_puts_most_prismatic_children_on_top():
    from diagrams.objects.planar import _chain_top_parity

    # Children 1, 3, 5, 7 / 2, 4, 6 / 3, 5 (odd) and 8 (even); ties keep odd on top.
    assert [_chain_top_parity(s) for s in ("PRPRPRP", "RPRPRPR", "RRPRPRRPR")] == [1, 0, 1]
    assert _chain_top_parity("RRRRRRRR") == 1


def test_a_chain_can_have_a_heavy_first_link():
    obj = get_object("planar_chain", spec="RR", first_mass=2.0)
    _, plant, _, instances, _ = _load(obj)
    masses = [plant.GetBodyByName(f"link_{i}", instances[0]).default_mass() for i in range(3)]
    assert masses == pytest.approx([2.0, 0.05, 0.05])
    with pytest.raises(ValueError, match="first_mass"):
        get_object("planar_chain", spec="RR", first_mass=0.0)


@pytest.mark.slow
def test_a_push_across_link_1_of_a_chain_held_by_its_heavy_first_link_turns_joint_0():
    """Chain "RR", link_0 of 2 kg: a push across link_1 turns joint_0 by most of the
    aimed 30 degrees while link_0 stays. With link_0 welded instead, the same push turned
    joint_0 4 degrees (the jam the ``first_fixed`` docstring describes)."""
    from diagrams.demo import build_push_diagram, execute_push, object_points_W
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
    from perception.evidence import PushCommand

    params = {"spec": "RR", "first_mass": 2.0, "link_length": 0.16}
    pd = build_push_diagram(
        Scenario(
            objects=[ObjectPlacement(name="planar_chain", params=params)],
            camera=CameraConfig(width=16, height=12, fps=1.0),
        )
    )
    plant, context = pd.station.plant, pd.plant_context
    key = next(iter(pd.station.objects))
    instance = pd.station.objects[key][1][0]
    joints = [plant.GetJointByName(n, instance) for n in ("joint_0", "joint_1")]
    joints[0].set_angle(context, math.radians(4.0))
    joints[1].set_angle(context, math.radians(-7.0))
    before = [j.get_angle(context) for j in joints]
    link_0 = plant.GetBodyByName("link_0", instance)
    p0 = plant.EvalBodyPoseInWorld(context, link_0).translation()
    direction = np.array([0.33, -0.94, 0.0]) / np.hypot(0.33, 0.94)  # across link_1
    command = PushCommand(
        contact_point_W=np.array([0.562, -0.193, 0.016]),
        direction_W=direction,
        distance=0.068,
        max_force=15.0,
        action="push:joint_0",
    )
    outcome = execute_push(
        pd, command, timeout=20.0, object_points=object_points_W(pd.station, context, key)
    )
    turned = [math.degrees(j.get_angle(context) - b) for j, b in zip(joints, before, strict=True)]
    moved = np.linalg.norm(plant.EvalBodyPoseInWorld(context, link_0).translation() - p0)
    assert outcome.phase == "done" and outcome.peak_force <= 15.0, outcome
    assert turned[0] < -20.0, turned
    assert moved < 0.003, moved


@pytest.mark.slow
def test_a_push_along_a_prismatic_link_of_chain_RPRPRPR_slides_it():
    """link_4 push_major moves joint_3 by 2 cm within the cap; with link_4 on the lower
    layer the fingertip landed on link_5 and pushed that (-0.1 mm)."""
    command, outcome = _one_primitive("chain_RPRPRPR", {}, "link_4", "push_major")
    unit, moved = outcome.displacements["chain_RPRPRPR"]["joint_3"]
    assert unit == "mm" and abs(moved) >= 20.0, outcome.displacements
    assert outcome.peak_force <= 1.1 * command.max_force, outcome.peak_force


def test_the_drawers_hold_their_openings_by_the_friction_of_their_slides():
    """A drawer left open stays open: with viscous damping alone (``slide_friction=None``)
    both drawers crept out by themselves, 3.4 mm in 10 s (the cabinet's compliance tilts
    it by 0.007 deg)."""
    from diagrams.demo import build_push_diagram
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario

    def opening_after(seconds, slide_friction):
        pd = build_push_diagram(
            Scenario(
                objects=[
                    ObjectPlacement(name="drawers", params={"slide_friction": slide_friction})
                ],
                camera=CameraConfig(width=16, height=12, fps=1.0),
            )
        )
        plant, context = pd.station.plant, pd.plant_context
        top = plant.GetJointByName("drawer_top_slide")
        bottom = plant.GetJointByName("drawer_bottom_slide")
        top.set_translation(context, 0.12)
        pd.simulator.Initialize()
        pd.simulator.AdvanceTo(seconds)
        return top.get_translation(context) - 0.12, bottom.get_translation(context)

    held = opening_after(4.0, 1.0)
    crept = opening_after(4.0, None)
    assert max(abs(v) for v in held) < 1e-4, held
    assert min(crept) > 5e-4, crept
    with pytest.raises(ValueError, match="slide_friction"):
        get_object("drawers", slide_friction=-1.0)
