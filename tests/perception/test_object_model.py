"""Tests of perception/object_model.py: SDFormat text that Drake loads, and the round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PrismaticJoint, RevoluteJoint, WeldJoint

from perception.evidence import DiscoveredBody, DiscoveredJoint, KinematicModel
from perception.kinematics import estimate_kinematic_structure
from perception.object_model import (
    ObjectModelConfig,
    body_box,
    box_inertia,
    convex_hull_obj,
    forward_kinematics,
    joint_name,
    link_name,
    object_model_sdf,
    predict_points,
    round_trip_error,
    write_object_model,
)
from tests.perception.test_kinematics import cabinet_scene


@pytest.fixture(scope="module")
def cabinet():
    rng = np.random.default_rng(0)
    scene = cabinet_scene(rng, background=False, noise=0.001)
    model = estimate_kinematic_structure(scene.motions)
    assert model.ok, model.message
    return scene, model


def load(sdf: str | None = None, path=None):
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    if sdf is not None:
        instances = parser.AddModelsFromString(sdf, "sdf")
    else:
        instances = parser.AddModels(str(path))
    plant.Finalize()
    return plant, instances[0]


def test_box_inertia_is_physical():
    rng = np.random.default_rng(1)
    for _ in range(20):
        pts = rng.normal(size=(50, 3)) * rng.uniform(0.01, 0.3, 3)
        box = body_box(pts, min_box_size=0.01)
        assert np.linalg.det(box.X_MB[:3, :3]) == pytest.approx(1.0)
        local = (pts - box.X_MB[:3, 3]) @ box.X_MB[:3, :3]
        assert np.all(np.abs(local) <= box.size / 2 + 1e-9)  # the box holds the points
        m, moments = box_inertia(box.size, 500.0)
        assert m == pytest.approx(500.0 * np.prod(box.size))
        assert np.all(moments > 0)
        a, b, c = moments
        assert a + b >= c and a + c >= b and b + c >= a
    flat = body_box(np.c_[rng.uniform(size=(30, 2)), np.zeros(30)], min_box_size=0.01)
    assert flat.size.min() == pytest.approx(0.01)
    with pytest.raises(ValueError, match="points: expected shape"):
        body_box(np.zeros((0, 3)))


def test_body_box_lies_along_the_edges_of_a_link_seen_unevenly():
    """A 38 x 11 cm blade turned 20 degrees, its middle hidden under another blade (an 11 cm
    strip across it at 95 degrees) and few features on one half of one end: the box lies
    along its edges (where the principal axes tilt it by degrees) and inside it."""
    rng = np.random.default_rng(3)
    yaw = math.radians(20.0)
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    local = np.c_[rng.uniform(-0.19, 0.19, 4000), rng.uniform(-0.055, 0.055, 4000)]
    keep = rng.uniform(size=4000) < np.where((local[:, 0] > 0) & (local[:, 1] < 0), 0.15, 1.0)
    strip = np.abs(local @ [math.cos(math.radians(5)), math.sin(math.radians(5))]) < 0.055
    local = local[keep & ~strip][:300]
    pts = np.c_[local @ R.T + [0.6, 0.0], rng.uniform(0.0, 0.008, len(local))]
    box = body_box(pts)
    axis = box.X_MB[:3, 0]
    assert abs(math.degrees(math.atan2(axis[1], axis[0])) % 180.0 - 20.0) < 0.5
    corners = np.array([[x, y, 0] for x in (-0.5, 0.5) for y in (-0.5, 0.5)]) * box.size
    inside = ((corners @ box.X_MB[:3, :3].T + box.X_MB[:3, 3])[:, :2] - [0.6, 0.0]) @ R
    assert np.all(np.abs(inside) <= [0.19 + 1e-3, 0.055 + 1e-3])
    # The principal axes alone tilt it (what the box was before).
    centred = pts - pts.mean(axis=0)
    pca = np.linalg.svd(centred, full_matrices=False)[2][0]
    assert abs(math.degrees(math.atan2(pca[1], pca[0])) % 180.0 - 20.0) > 3.0


def test_the_geometry_leaves_out_a_few_points_apart_from_the_body():
    """A 16 x 10 cm link with 95 features and 4 mislabelled ones on the next link, 6-8 cm
    beyond its end (planar chain task): the box is the link's, not 24 cm long."""
    from perception.object_model import ObjectModelConfig, main_points

    rng = np.random.default_rng(7)
    link = np.c_[rng.uniform(0.0, 0.16, 95), rng.uniform(-0.05, 0.05, 95), np.zeros(95)]
    stray = np.c_[rng.uniform(0.22, 0.24, 4), rng.uniform(-0.02, 0.02, 4), np.zeros(4)]
    pts = np.concatenate([link, stray])
    kept = main_points(pts)
    assert len(kept) == 95 and kept[:, 0].max() <= 0.16
    assert body_box(kept).size[0] == pytest.approx(0.16, abs=0.01)
    assert body_box(pts).size[0] > 0.22  # what it was
    # A body in two halves of like size, or share 0, keeps everything.
    halves = np.concatenate([link, link + [0.5, 0.0, 0.0]])
    assert len(main_points(halves)) == 190
    assert len(main_points(pts, share=0.0)) == 99
    for bad in ({"stray_share": 0.5}, {"stray_spacing": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ObjectModelConfig(**bad)


def test_convex_hull_obj_faces_point_outwards():
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(60, 3))
    text = convex_hull_obj(pts)
    verts = np.array(
        [
            [float(x) for x in line.split()[1:]]
            for line in text.splitlines()
            if line.startswith("v ")
        ]
    )
    faces = [
        [int(x) - 1 for x in line.split()[1:]]
        for line in text.splitlines()
        if line.startswith("f ")
    ]
    centre = verts.mean(axis=0)
    for a, b, c in faces:
        n = np.cross(verts[b] - verts[a], verts[c] - verts[a])
        assert n @ (verts[a] - centre) > 0
    assert convex_hull_obj(np.c_[rng.uniform(size=(30, 2)), np.zeros(30)]) is None  # coplanar


def test_sdf_loads_into_a_plant_with_the_right_joints(cabinet):
    scene, model = cabinet
    sdf = object_model_sdf(model, name="cabinet")
    plant, instance = load(sdf)
    assert plant.HasModelInstanceNamed("cabinet")
    for j in model.joints:
        joint = plant.GetJointByName(joint_name(j.parent, j.child), instance)
        if j.type == "revolute":
            assert isinstance(joint, RevoluteJoint)
            np.testing.assert_allclose(joint.revolute_axis(), j.axis, atol=1e-9)
            assert joint.position_lower_limits()[0] < j.q_range[0]
            assert joint.position_upper_limits()[0] > j.q_range[1]
        elif j.type == "prismatic":
            assert isinstance(joint, PrismaticJoint)
            np.testing.assert_allclose(joint.translation_axis(), j.axis, atol=1e-9)
        elif j.type == "rigid":
            assert isinstance(joint, WeldJoint)
    root_weld = plant.GetJointByName(joint_name(-1, model.root), instance)
    assert isinstance(root_weld, WeldJoint)
    assert plant.num_positions() == 2  # one revolute, one prismatic; the rest is welded
    for b in model.bodies:
        body = plant.GetBodyByName(link_name(b.id), instance)
        assert body.default_mass() > 0


def test_written_files_load_and_the_write_is_atomic(cabinet, tmp_path):
    _, model = cabinet
    path = write_object_model(model, tmp_path / "out", name="cabinet")
    assert path.exists() and path.suffix == ".sdf"
    meshes = sorted(p.name for p in path.parent.glob("*.obj"))
    assert meshes == [f"cabinet_{link_name(b.id)}.obj" for b in model.bodies]
    assert not list(path.parent.glob(".*tmp"))  # no temporary files left behind
    plant, _ = load(path=path)
    assert plant.num_positions() == 2
    # Rewriting replaces the file in one step.
    path2 = write_object_model(
        model, tmp_path / "out", name="cabinet", config=ObjectModelConfig(convex_hull_meshes=False)
    )
    assert path2 == path and "<mesh>" not in path.read_text()


def test_round_trip_numpy_matches_multibody_plant(cabinet):
    scene, model = cabinet
    sdf = object_model_sdf(model, name="cabinet")
    plant, instance = load(sdf)
    context = plant.CreateDefaultContext()
    poses = forward_kinematics(model)
    num_t = next(iter(poses.values())).shape[0]
    assert num_t == scene.motions.t.shape[0]
    for t in range(0, num_t, 7):
        for j in model.joints:
            if j.type == "revolute":
                plant.GetJointByName(joint_name(j.parent, j.child), instance).set_angle(
                    context, j.q[t]
                )
            elif j.type == "prismatic":
                plant.GetJointByName(joint_name(j.parent, j.child), instance).set_translation(
                    context, j.q[t]
                )
        for b in model.bodies:
            X_WB = plant.EvalBodyPoseInWorld(
                context, plant.GetBodyByName(link_name(b.id), instance)
            )
            np.testing.assert_allclose(X_WB.GetAsMatrix4(), poses[b.id][t], atol=1e-9)


def test_round_trip_reproduces_the_observed_points(cabinet):
    scene, model = cabinet
    observed = {b.id: scene.trajectories[b.id] for b in model.bodies}
    K = np.array([[554.0, 0.0, 320.0], [0.0, 554.0, 240.0], [0.0, 0.0, 1.0]])
    report = round_trip_error(model, observed, K=K)
    print(
        f"round trip: {1000 * report.rms_m:.2f} mm, {report.rms_px:.2f} px RMS "
        f"over {report.num_points} points"
    )
    assert report.rms_m < 0.003  # 1 mm feature noise
    assert report.rms_px < 2.0
    assert report.per_body_m[2] < 0.004
    # With the joints held at zero the moving bodies are far off: the test can fail.
    frozen = round_trip_error(
        model, observed, q={2: np.zeros(len(scene.motions.t)), 3: np.zeros(len(scene.motions.t))}
    )
    assert frozen.rms_m > 5 * report.rms_m
    with pytest.raises(ValueError, match="observed: body 99"):
        round_trip_error(model, {99: observed[1]})


def test_free_body_floats_and_world_rigid_welds():
    pts = np.random.default_rng(3).normal(size=(20, 3)) * 0.05
    model = KinematicModel(
        bodies=(
            DiscoveredBody(id=0, points=pts, feature_ids=-np.ones(20)),
            DiscoveredBody(id=1, points=pts + 0.3, feature_ids=-np.ones(20)),
        ),
        joints=(
            DiscoveredJoint(parent=-1, child=0, type="disconnected", confidences=[0, 0, 0, 1]),
            DiscoveredJoint(parent=-1, child=1, type="rigid", confidences=[1, 0, 0, 0]),
        ),
        root=-1,
    )
    plant, instance = load(object_model_sdf(model))
    assert plant.GetBodyByName(link_name(0), instance).is_floating_base_body()
    assert not plant.GetBodyByName(link_name(1), instance).is_floating_base_body()
    moved = {0: np.tile(RigidTransform([0.1, 0.0, 0.0]).GetAsMatrix4(), (3, 1, 1))}
    pred = predict_points(model, base_poses=moved)
    np.testing.assert_allclose(pred[0][:, 1], pts + [0.1, 0.0, 0.0])
    np.testing.assert_allclose(pred[1][:, 2], pts + 0.3)


def test_bad_input_raises_value_error():
    bad = KinematicModel(bodies=(), joints=(), ok=False, message="no evidence")
    with pytest.raises(ValueError, match="model: not ok"):
        object_model_sdf(bad)
    good = KinematicModel(
        bodies=(DiscoveredBody(id=0, points=np.eye(3), feature_ids=[-1, -1, -1]),), joints=()
    )
    with pytest.raises(ValueError, match="name: expected a model name"):
        object_model_sdf(good, name="bad name!")
    with pytest.raises(ValueError, match="density"):
        ObjectModelConfig(density=0.0)
