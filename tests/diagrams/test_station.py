"""Tests of diagrams.scenario and diagrams.station (structure, camera, short simulations)."""

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario, dump_scenario, load_scenario
from diagrams.station import (
    MakeStation,
    arm_gravity_torque,
    camera_pose_from_look_at,
    save_meshcat_replay,
)

SMALL = "camera: {width: 160, height: 120}\n"
PORTS_IN = ["arm.torque"]
PORTS_OUT = [
    "arm.state",
    "camera0.rgb_image",
    "camera0.depth_image",
    "camera0.label_image",
    "plant.contact_results",
    "plant.body_poses",
    "query_object",
]


@pytest.fixture(scope="module")
def station():
    return MakeStation(load_scenario(SMALL))


def _catalog_available() -> bool:
    try:
        from diagrams.objects import get_object, object_names  # noqa: F401
    except ImportError:
        return False
    return True


def test_structure_and_port_names(station):
    diagram = station.diagram
    assert diagram.get_name() == "station"
    for name in ("plant", "scene_graph", "camera0"):
        assert diagram.HasSubsystemNamed(name), name
    assert not diagram.HasSubsystemNamed("meshcat_visualizer")
    inputs = [diagram.get_input_port(i).get_name() for i in range(diagram.num_input_ports())]
    outputs = [diagram.get_output_port(i).get_name() for i in range(diagram.num_output_ports())]
    assert inputs == PORTS_IN
    assert outputs == PORTS_OUT
    assert diagram.GetInputPort("arm.torque").size() == 7
    assert diagram.GetOutputPort("arm.state").size() == 14
    plant = station.plant
    assert plant.is_finalized() and plant.time_step() == pytest.approx(0.002)
    assert plant.GetModelInstanceName(station.arm) == "iiwa14"
    for model in ("table", "floor"):
        assert plant.HasModelInstanceNamed(model)
    assert station.objects == {}
    # The arm's base is welded at the world origin.
    context = plant.CreateDefaultContext()
    X_WB = plant.GetBodyByName("iiwa_link_0", station.arm).EvalPoseInWorld(context)
    np.testing.assert_allclose(X_WB.GetAsMatrix4(), np.eye(4), atol=1e-12)


def test_camera_calibration(station):
    cam = station.camera
    assert (cam.name, cam.width, cam.height, cam.fps) == ("camera0", 160, 120, 30.0)
    assert (cam.depth_min_m, cam.depth_max_m) == (0.1, 3.0)
    f = 0.5 * 120 / np.tan(np.deg2rad(45.0) / 2)
    np.testing.assert_allclose(cam.K[[0, 1], [0, 1]], [f, f])
    np.testing.assert_allclose(cam.K[2], [0, 0, 1])
    assert not cam.K.flags.writeable and not cam.X_WC.flags.writeable
    R, p = cam.X_WC[:3, :3], cam.X_WC[:3, 3]
    np.testing.assert_allclose(p, [0.6, -0.8, 0.75])
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    target = np.array([0.6, 0.0, 0.05])
    np.testing.assert_allclose(R[:, 2], (target - p) / np.linalg.norm(target - p), atol=1e-12)
    assert R[2, 0] == pytest.approx(0.0, abs=1e-12)  # image x is horizontal
    assert R[2, 1] < 0.0  # image down (+y) points down in the world


def test_camera_pose_from_look_at_rejects_bad_points():
    with pytest.raises(ValueError, match="target_m"):
        camera_pose_from_look_at([0, 0, 1], [0, 0, 1])
    with pytest.raises(ValueError, match="vertical"):
        camera_pose_from_look_at([0, 0, 1], [0, 0, 0])
    with pytest.raises(ValueError, match="position_m"):
        camera_pose_from_look_at([0, np.nan, 1], [1, 0, 0])


def _simulate(station, torque_fn, duration_s=0.1):
    diagram = station.diagram
    context = diagram.CreateDefaultContext()
    plant_context = station.plant.GetMyContextFromRoot(context)
    diagram.GetInputPort("arm.torque").FixValue(context, torque_fn(plant_context))
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(duration_s)
    return diagram.GetOutputPort("arm.state").Eval(context)


def test_gravity_compensation_holds_the_arm_and_zero_torque_does_not(station):
    q0 = station.arm_q0()
    x_held = _simulate(station, lambda pc: arm_gravity_torque(station.plant, pc, station.arm))
    np.testing.assert_allclose(x_held[:7], q0, atol=1e-3)
    np.testing.assert_allclose(x_held[7:], 0.0, atol=1e-2)
    x_free = _simulate(station, lambda pc: np.zeros(7))
    assert np.max(np.abs(x_free[:7] - q0)) > 0.01  # it sags under gravity
    assert np.all(np.isfinite(x_free))


def _images(station, q=None):
    """Render the camera with the arm at ``q`` (default: the scenario's posture)."""
    diagram = station.diagram
    context = diagram.CreateDefaultContext()
    plant_context = station.plant.GetMyContextFromRoot(context)
    if q is not None:
        station.plant.SetPositions(plant_context, station.arm, q)
    torque = arm_gravity_torque(station.plant, plant_context, station.arm)
    diagram.GetInputPort("arm.torque").FixValue(context, torque)
    # The discrete camera samples in its periodic update at t = 0, done by the first step.
    Simulator(diagram, context).AdvanceTo(1e-4)
    label = diagram.GetOutputPort("camera0.label_image").Eval(context).data[..., 0]
    depth = diagram.GetOutputPort("camera0.depth_image").Eval(context).data[..., 0]
    rgb = diagram.GetOutputPort("camera0.rgb_image").Eval(context).data
    return label, depth, rgb


def test_images_show_the_table_and_the_arm_bodies(station):
    plant = station.plant
    arm_bodies = {int(b) for b in plant.GetBodyIndices(station.arm)}
    table = int(plant.GetBodyByName("table_link").index())
    label, depth, rgb = _images(station)
    assert label.shape == depth.shape == (120, 160) and rgb.shape == (120, 160, 4)
    # The optical axis meets the table top (z = 0) where the centre pixel looks.
    R, p = station.camera.X_WC[:3, :3], station.camera.X_WC[:3, 3]
    expected_depth = p[2] / -R[2, 2]  # distance along the camera z axis to the plane z = 0
    cy, cx = 59, 79  # the principal point is (79.5, 59.5): average the four centre pixels
    assert label[cy, cx] == table
    assert np.mean(depth[cy : cy + 2, cx : cx + 2]) == pytest.approx(expected_depth, abs=0.01)
    assert arm_bodies & set(np.unique(label).tolist())  # the base of the arm is in view
    # Reaching over the table, the forearm and fingertip come into view.
    q = np.deg2rad([0.0, 60.0, 0.0, -60.0, 0.0, 60.0, 0.0])
    label, _, rgb = _images(station, q)
    seen = set(np.unique(label).tolist())
    for name in ("iiwa_link_5", "iiwa_link_7"):
        assert int(plant.GetBodyByName(name, station.arm).index()) in seen, name
    # The red fingertip colours some pixels red.
    tip = label == int(plant.GetBodyByName("iiwa_link_7", station.arm).index())
    assert np.mean(rgb[tip][:, 0]) > np.mean(rgb[tip][:, 2])


def _camera_holds(station) -> list[str]:
    camera = station.diagram.GetSubsystemByName("camera0")
    return sorted(s.get_name() for s in camera.GetSystems() if s.get_name().endswith("_hold"))


def test_camera_samples_only_the_exported_images(station):
    """One sensor; a hold per exported image, none on the 16-bit depth (a second render)."""
    camera = station.diagram.GetSubsystemByName("camera0")
    names = sorted(s.get_name() for s in camera.GetSystems())
    assert names == ["color_image_hold", "depth_image_32f_hold", "label_image_hold", "rgbd_sensor"]
    sensor = camera.GetSubsystemByName("rgbd_sensor")
    held = {}
    for (system, _), (source, index) in camera.connection_map().items():
        assert source is sensor
        held[system.get_name()] = sensor.get_output_port(index).get_name()
        # Every hold ticks at the camera's rate, first at t = 0.
        assert (system.period(), system.offset()) == (pytest.approx(1.0 / 30.0), 0.0)
    assert held == {
        "color_image_hold": "color_image",
        "depth_image_32f_hold": "depth_image_32f",
        "label_image_hold": "label_image",
    }


def test_label_image_on_demand_matches_the_sampled_one():
    sampled = MakeStation(load_scenario(SMALL))
    lazy = MakeStation(load_scenario("camera: {width: 160, height: 120, label_image: on_demand}"))
    assert _camera_holds(lazy) == ["color_image_hold", "depth_image_32f_hold"]
    assert _camera_holds(sampled) == [
        "color_image_hold",
        "depth_image_32f_hold",
        "label_image_hold",
    ]
    q = np.deg2rad([0.0, 60.0, 0.0, -60.0, 0.0, 60.0, 0.0])
    label_sampled, depth_sampled, _ = _images(sampled, q)
    label_lazy, depth_lazy, _ = _images(lazy, q)
    # Same camera, same scene: the same labels (the arm reaching over the table included).
    np.testing.assert_array_equal(label_lazy, label_sampled)
    np.testing.assert_array_equal(depth_lazy, depth_sampled)
    assert len(np.unique(label_lazy)) >= 4
    # On demand follows the current configuration; the sampled image waits for a tick.
    diagram = lazy.diagram
    context = diagram.CreateDefaultContext()
    before = diagram.GetOutputPort("camera0.label_image").Eval(context).data[..., 0].copy()
    lazy.plant.SetPositions(lazy.plant.GetMyContextFromRoot(context), lazy.arm, q)
    after = diagram.GetOutputPort("camera0.label_image").Eval(context).data[..., 0]
    np.testing.assert_array_equal(after, label_sampled)
    assert np.any(after != before)


def test_bad_label_image_mode_names_the_field():
    with pytest.raises(ValueError, match="camera.label_image"):
        load_scenario("camera: {label_image: sometimes}")


def test_scenario_yaml_round_trip(tmp_path):
    scenario = Scenario(
        time_step_s=0.001,
        contact_model="hydroelastic_with_fallback",
        arm_q0_deg=[0.0, 10.0, 0.0, -90.0, 0.0, 80.0, 5.0],
        objects=[
            ObjectPlacement(name="laptop", pose=[0.6, 0.1, 0.0, 0.0, 0.0, 45.0]),
            ObjectPlacement(
                name="drawers",
                params={"width": 0.3, "n": 2, "open": True, "color": "blue"},
                model_name="drawers_b",
            ),
        ],
        camera=CameraConfig(width=320, height=240, fps=15.0, position_m=[1.5, 0.0, 0.8]),
        meshcat=True,
        random_seed=7,
    )
    text = dump_scenario(scenario)
    loaded = load_scenario(text)
    assert loaded == scenario
    assert type(loaded.objects[1].params["open"]) is bool
    assert type(loaded.objects[1].params["n"]) is int
    path = tmp_path / "scenario.yaml"
    dump_scenario(scenario, path)
    assert load_scenario(path) == scenario
    assert load_scenario(str(path)) == scenario
    assert load_scenario("") == Scenario()  # every field has a default


@pytest.mark.parametrize(
    "text, field",
    [
        ("time_step_s: fast", "time_step_s"),
        ("time_step_s: -0.001", "time_step_s"),
        ("tim_step_s: 0.001", "tim_step_s"),
        ("camera: {widht: 320}", "camera.widht"),
        ("camera: {fov_y_deg: 190}", "camera.fov_y_deg"),
        ("camera: 3", "camera"),
        ("objects: [{name: laptop}, {name: box, pose: [1, 2, 3]}]", "objects[1].pose"),
        ("objects: [{name: box, params: {size: [1, 2]}}]", "objects[0].params"),
        ("contact_model: springs", "contact_model"),
        ("arm_q0_deg: [0, 0, 0]", "arm_q0_deg"),
    ],
)
def test_bad_scenario_field_names_the_field(text, field):
    with pytest.raises(ValueError) as info:
        load_scenario(text)
    assert field in str(info.value)


def test_bad_scenario_inputs():
    with pytest.raises(ValueError, match="malformed YAML"):
        load_scenario("camera: [")
    with pytest.raises(OSError):
        load_scenario("/nonexistent/scenario.yaml")
    with pytest.raises(ValueError, match="time_step_s"):
        MakeStation(Scenario(time_step_s=0.0))
    with pytest.raises(ValueError, match="scenario"):
        MakeStation({"time_step_s": 0.002})


def test_meshcat_visualizer_and_replay(tmp_path):
    meshcat = Meshcat()
    empty_html = meshcat.StaticHtml()
    station = MakeStation(load_scenario(SMALL), meshcat=meshcat)
    assert station.meshcat is meshcat
    for name in ("meshcat_visualizer", "contact_visualizer"):
        assert station.diagram.HasSubsystemNamed(name)
    meshcat.StartRecording()
    _simulate(station, lambda pc: arm_gravity_torque(station.plant, pc, station.arm), 0.05)
    path = save_meshcat_replay(meshcat, tmp_path / "replay.html")
    html = path.read_text(encoding="utf-8")
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:200].lower()
    assert len(html) > len(empty_html) + 10_000  # the scene and its animation are embedded
    assert [p.name for p in tmp_path.iterdir()] == ["replay.html"]  # no temporary left
    assert path.stat().st_mode & 0o777 == 0o644


@pytest.mark.skipif(not _catalog_available(), reason="diagrams.objects not available yet")
def test_unknown_object_lists_known_names():
    from diagrams.objects import object_names

    known = object_names()
    assert known
    scenario = load_scenario(SMALL + "objects: [{name: no_such_object_xyz}]")
    with pytest.raises(ValueError) as info:
        MakeStation(scenario)
    assert "no_such_object_xyz" in str(info.value)
    assert known[0] in str(info.value)


@pytest.mark.skipif(not _catalog_available(), reason="diagrams.objects not available yet")
def test_broken_model_file_names_the_file(tmp_path):
    bad = tmp_path / "broken.sdf"
    bad.write_text("<sdf version='1.9'><model name='x'><link name='a'></model></sdf>")
    with pytest.raises(ValueError) as info:
        MakeStation(load_scenario(SMALL + f"objects: [{{name: '{bad}'}}]"))
    assert "broken.sdf" in str(info.value)
    missing = tmp_path / "missing.sdf"
    with pytest.raises((ValueError, OSError)) as info:
        MakeStation(load_scenario(SMALL + f"objects: [{{name: '{missing}'}}]"))
    assert "missing.sdf" in str(info.value)


@pytest.mark.skipif(not _catalog_available(), reason="diagrams.objects not available yet")
def test_station_with_a_catalog_object():
    from diagrams.objects import object_names

    name = object_names()[0]
    station = MakeStation(load_scenario(SMALL + f"objects: [{{name: {name}}}]"))
    assert list(station.objects) == [name]
    obj, instances = station.objects[name]
    assert instances and all(
        station.plant.HasModelInstanceNamed(station.plant.GetModelInstanceName(i))
        for i in instances
    )
    label, _, _ = _images(station)
    object_bodies = {int(b) for i in instances for b in station.plant.GetBodyIndices(i)}
    assert object_bodies & set(np.unique(label).tolist())  # the camera sees the object


@pytest.mark.skipif(not _catalog_available(), reason="diagrams.objects not available yet")
def test_a_flat_object_rests_on_the_table():
    """Hydroelastic defaults: a flat two-link tool lies still (point contact rocks it ~1 cm)."""
    from diagrams.objects import object_names

    name = "scissors" if "scissors" in object_names() else object_names()[0]
    station = MakeStation(load_scenario(SMALL + f"objects: [{{name: {name}}}]"))
    plant = station.plant
    _, instances = station.objects[name]
    bodies = [plant.get_body(b) for i in instances for b in plant.GetBodyIndices(i)]
    diagram = station.diagram
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    before = [b.EvalPoseInWorld(plant_context).translation().copy() for b in bodies]
    torque = arm_gravity_torque(plant, plant_context, station.arm)
    diagram.GetInputPort("arm.torque").FixValue(context, torque)
    Simulator(diagram, context).AdvanceTo(0.3)
    after = [b.EvalPoseInWorld(plant_context).translation() for b in bodies]
    moved = max(np.linalg.norm(a - b) for a, b in zip(before, after, strict=True))
    assert moved < 1e-3
