"""System tests of the ConfigurationEstimator: a phase sequence and synthetic tracks on its
inputs, stepped in time; and the one-diagram closed loop in the station (slow)."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from perception.evidence import PushCommand
from systems.configuration_estimator import ConfigurationEstimator, ConfigurationObservation
from systems.push_controller import Phase
from tests.diagrams.test_manipulate_cli import (
    _camera,
    _door_file,
    _leaf_points,
    _render_door,
    _rotz,
    _smooth_texture,
    _tracks,
    _view_tracks,
)

HINGE = np.array([0.5, 0.2, 0.0])


@pytest.fixture(scope="module")
def door(tmp_path_factory):
    from diagrams.manipulate import load_target_model

    return load_target_model(_door_file(tmp_path_factory.mktemp("door")))


def _leaf_tracks(start_deg, end_deg, t0, *, seed=0):
    """Tracks of 40 leaf points turning from ``start_deg`` to ``end_deg``, from time t0."""
    leaf = _leaf_points(np.random.default_rng(seed), 40, 0.0)
    tracks = _tracks(
        _rotz(leaf, HINGE, math.radians(start_deg)),
        _rotz(leaf, HINGE, math.radians(end_deg)),
        _camera(),
    )
    return dataclasses.replace(tracks, t=t0 + np.array([0.0, 0.1, 0.2]))


class _Rig:
    """The estimator alone, its inputs fixed and changed between simulation steps."""

    def __init__(self, model, q0, **kwargs):
        self.dut = ConfigurationEstimator(model, q0, **kwargs)
        self.simulator = Simulator(self.dut)
        self.context = self.simulator.get_mutable_context()
        self.set(Phase.IDLE, None)
        self.simulator.Initialize()

    def set(self, phase, tracks, command=None):
        self.dut.GetInputPort("phase").FixValue(self.context, [float(phase)])
        self.dut.GetInputPort("tracks").FixValue(self.context, tracks)
        self.dut.GetInputPort("command").FixValue(self.context, command)

    def step(self, phase, tracks, dt=0.3, command=None):
        self.set(phase, tracks, command)
        self.simulator.AdvanceTo(self.context.get_time() + dt)
        return self

    def out(self, name):
        return self.dut.GetOutputPort(name).Eval(self.context)


def test_an_interaction_adds_the_approach_and_the_push_windows(door):
    rig = _Rig(door, {"joint_0_1": math.radians(10.0)})
    assert rig.out("q_estimate")["joint_0_1"] == pytest.approx(math.radians(10.0))
    assert rig.out("observation") is None
    ids = [rig.out("interaction")]
    rig.step(Phase.APPROACH, None)  # the tracker restarts: interaction 1's approach window
    ids.append(rig.out("interaction"))
    t_push = rig.context.get_time()
    approach = _leaf_tracks(10.0, 13.0, t0=0.0)  # the approach brushed the leaf: 3 degrees
    rig.step(Phase.PUSH, approach)
    ids.append(rig.out("interaction"))
    assert rig.dut.get_state(rig.context).approach is approach or (
        rig.dut.get_state(rig.context).approach.num_features == approach.num_features
    )
    push = _leaf_tracks(13.0, 17.0, t0=t_push + 0.1)  # the restarted window: 4 degrees more
    rig.step(Phase.RETRACT, push).step(Phase.DONE, push)
    ids.append(rig.out("interaction"))
    q = rig.out("q_estimate")["joint_0_1"]
    assert math.degrees(q) == pytest.approx(17.0, abs=0.3)
    obs = rig.out("observation")
    assert isinstance(obs, ConfigurationObservation)
    assert obs.status == "observed" and obs.interaction == 1 and "joint_0_1" in obs.message
    assert obs.details["joint_0_1"]["approach_change"] == pytest.approx(
        math.radians(3.0), abs=math.radians(0.3)
    )
    assert obs.q_before["joint_0_1"] == pytest.approx(math.radians(10.0))
    assert obs.num_features == 40
    # The tracker's interaction: fresh at the start and at the push phase, kept after.
    assert ids == [2, 3, 4, 4]
    # The clearance points follow the estimate.
    door.set_configuration({"joint_0_1": q})
    np.testing.assert_allclose(rig.out("object_points"), door.surface_points_W(0.01))
    # DONE held: nothing more happens until the next interaction starts.
    rig.step(Phase.DONE, push)
    assert rig.out("observation") is obs or rig.out("observation").t == obs.t
    rig.step(Phase.APPROACH, None)
    assert rig.out("interaction") == 5


def test_the_view_at_the_end_reads_a_leaf_the_push_window_never_saw(door):
    """With the tracker's last view on ``view``, a leaf hidden through the push window is
    read from the approach's first frame to that view."""
    from perception.evidence import CameraView

    rng = np.random.default_rng(9)
    textures = (_smooth_texture(rng, (170, 320)), _smooth_texture(rng, (900, 800)))
    rgb0, depth0, X_WC, leaf0 = _render_door(0.3, textures)
    rgb1, depth1, _, leaf1 = _render_door(0.3 + math.radians(7.0), textures)
    approach = dataclasses.replace(
        _view_tracks(rgb0, depth0, X_WC, np.zeros_like(leaf0)), t=np.array([0.0, 0.2])
    )
    results = []
    for view in (None, CameraView(rgb1, depth1, np.zeros_like(leaf1))):
        rig = _Rig(door, {"joint_0_1": 0.3})
        rig.dut.GetInputPort("view").FixValue(rig.context, view)
        rig.step(Phase.APPROACH, None)
        t_push = rig.context.get_time()
        push = dataclasses.replace(
            _view_tracks(rgb0, depth0, X_WC, leaf0 | leaf1), t=t_push + np.array([0.1, 0.2])
        )
        rig.step(Phase.PUSH, approach).step(Phase.DONE, push)
        results.append(rig.out("q_estimate")["joint_0_1"] - 0.3)
    assert results[0] == pytest.approx(0.0, abs=1e-9)  # blind without the view
    assert math.degrees(results[1]) == pytest.approx(7.0, abs=0.3)


def test_tracks_that_did_not_restart_span_the_whole_interaction(door):
    """A push phase shorter than a camera frame: the tracker never restarted, so the tracks
    at the end are the approach window's, covering the whole interaction: they are used
    alone (adding the approach snapshot to them would count its motion twice)."""
    rig = _Rig(door, {"joint_0_1": 0.0})
    rig.step(Phase.APPROACH, None)
    rig.step(Phase.PUSH, _leaf_tracks(0.0, 3.0, t0=0.0))
    rig.step(Phase.DONE, _leaf_tracks(0.0, 8.0, t0=0.0))
    assert math.degrees(rig.out("q_estimate")["joint_0_1"]) == pytest.approx(8.0, abs=0.3)


def test_a_refused_command_and_unusable_tracks_keep_the_estimate(door):
    rig = _Rig(door, {"joint_0_1": 0.2})
    rig.step(Phase.APPROACH, None).step(Phase.REJECTED, None)
    obs = rig.out("observation")
    assert obs.status == "rejected" and rig.out("q_estimate")["joint_0_1"] == 0.2
    # Tracks without depth: a normal state reported on the port, not an exception.
    no_depth = dataclasses.replace(_leaf_tracks(11.0, 20.0, t0=0.0), xyz=None)
    rig.step(Phase.APPROACH, None).step(Phase.DONE, no_depth)
    obs = rig.out("observation")
    assert obs.status == "failed" and "xyz" in obs.message and obs.interaction == 2
    assert rig.out("q_estimate")["joint_0_1"] == 0.2
    rig.step(Phase.APPROACH, None).step(Phase.DONE, "not tracks")
    assert rig.out("observation").status == "failed"
    # A value that is no controller phase is ignored.
    rig.step(42.0, None)
    state = rig.dut.get_state(rig.context)
    assert state.window == "idle" and state.count == 3


def test_the_command_names_the_pushed_body(door):
    rig = _Rig(door, {"joint_0_1": 0.0})
    command = PushCommand(
        contact_point_W=np.array([0.7, 0.19, 0.08]),
        direction_W=np.array([0, 1.0, 0]),
        distance=0.02,
        link=1,
    )
    rig.step(Phase.APPROACH, None, command=command)
    assert rig.dut.get_state(rig.context).pushed == "body_1"
    rig.step(Phase.DONE, _leaf_tracks(0.0, 5.0, t0=0.0), command=command)
    assert rig.out("observation").pushed == "body_1"


def test_bad_arguments(door):
    with pytest.raises(ValueError, match="model: expected a TargetModel"):
        ConfigurationEstimator(object())
    with pytest.raises(ValueError, match="update_period"):
        ConfigurationEstimator(door, update_period=0.0)
    with pytest.raises(ValueError, match="config"):
        ConfigurationEstimator(door, config={"inlier_m": 0.01})
    with pytest.raises(ValueError, match="hinge"):
        ConfigurationEstimator(door, {"hinge": 0.1})


def _scissors_model(tmp_path):
    from diagrams.manipulate import load_target_model
    from diagrams.objects import get_object

    (_, text), *_ = get_object("scissors").model_texts()
    path = tmp_path / "scissors.sdf"
    path.write_text(text)
    return load_target_model(path)


def test_the_one_diagram_loop_is_wired_and_steps(tmp_path):
    """Built with a tiny camera: every port of the loop is connected, the first push is
    planned at once and the estimator restarts the tracker for its approach."""
    from diagrams.manipulation_diagram import build_manipulation_diagram
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario

    model = _scissors_model(tmp_path)
    scenario = Scenario(
        objects=[ObjectPlacement(name="scissors")], camera=CameraConfig(width=64, height=48)
    )
    md = build_manipulation_diagram(scenario, model, "scissors_pivot=-12deg")
    dot = md.diagram.GetGraphvizString(max_depth=1)
    for name in ("feature_tracker", "push_controller", "configuration_estimator"):
        assert name in dot
    # The controller clears the depth points above the table and the model's link boxes.
    assert md.clearance is not None and "clearance_cloud" in dot
    ctx = md.controller.GetMyContextFromRoot(md.context)
    cleared = md.controller.GetInputPort("object_points").Eval(ctx)
    boxes = md.estimator.GetOutputPort("object_points").Eval(
        md.estimator.GetMyContextFromRoot(md.context)
    )
    # (Flat 8 mm scissors at 64x48 show no depth pixel above the 8 mm floor of the cloud;
    # tests/systems/test_clearance_cloud.py checks the depth part.)
    assert len(cleared) >= len(boxes) > 0
    np.testing.assert_allclose(cleared[len(cleared) - len(boxes) :], boxes)
    assert np.all(cleared[: len(cleared) - len(boxes), 2] > 0.008)
    assert md.status().status == "moving" and md.status().pushes == 1
    status = md.run(0.3, step_s=0.1)
    assert status.status == "moving"
    ctx = md.estimator.GetMyContextFromRoot(md.context)
    assert md.estimator.get_state(ctx).window == "approach"
    assert md.estimator.GetOutputPort("interaction").Eval(ctx) == 3
    tracks = md.tracker.GetOutputPort("tracks").Eval(md.tracker.GetMyContextFromRoot(md.context))
    assert tracks.num_frames >= 2
    assert md.q_estimate()["scissors_pivot"] == 0.0
    with pytest.raises(ValueError, match="max_time_s"):
        md.run(0.0)
    # A plant state to start from: the explored scene's, of the plant's size.
    plant = md.station.plant
    x = plant.GetPositionsAndVelocities(plant.GetMyContextFromRoot(md.context))
    again = build_manipulation_diagram(scenario, model, "scissors_pivot=-12deg", plant_state=x)
    y = again.station.plant.GetPositionsAndVelocities(
        again.station.plant.GetMyContextFromRoot(again.context)
    )
    np.testing.assert_allclose(y, x)
    with pytest.raises(ValueError, match="plant_state: expected"):
        build_manipulation_diagram(scenario, model, "scissors_pivot=-12deg", plant_state=x[:3])


@pytest.mark.slow
def test_the_one_diagram_loop_reaches_a_target_on_scissors(tmp_path):
    """Scissors free on the table to -12 degrees of their pivot (a few minutes), with every
    joint change re-perceived from the camera inside the diagram (the arm parks out of view
    after each push, the diagram's default): the truth is within 2 degrees of the target,
    and the estimate the planner stopped on within 1.5 of the truth."""
    from diagrams.manipulation_diagram import build_manipulation_diagram
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
    from systems.target_configuration_planner import TargetPlannerConfig

    model = _scissors_model(tmp_path)
    scenario = Scenario(
        objects=[ObjectPlacement(name="scissors")], camera=CameraConfig(width=640, height=480)
    )
    md = build_manipulation_diagram(
        scenario, model, "scissors_pivot=-12deg", planner_config=TargetPlannerConfig(budget=4)
    )
    status = md.run(90.0)
    obj, instances = md.station.objects["scissors"]
    plant = md.station.plant
    truth = obj.ground_truth(plant, plant.GetMyContextFromRoot(md.context), instances)
    q_true = next(j.q for j in truth.joints if j.name == "scissors_pivot")
    estimator_ctx = md.estimator.GetMyContextFromRoot(md.context)
    observation = md.estimator.GetOutputPort("observation").Eval(estimator_ctx)
    assert observation is not None and observation.status == "observed", observation
    assert status.status == "reached", status.message
    q = md.q_estimate()["scissors_pivot"]
    assert abs(q - math.radians(-12.0)) <= math.radians(2.0)
    # The goal, in the simulator's truth.
    assert abs(q_true - math.radians(-12.0)) <= math.radians(2.0), math.degrees(q_true)
    # The estimate lags the truth by 1.03 deg here (-11.36 against -12.38): link_a, which
    # stays still, is registered 0.08, 0.30 and 0.64 deg turned with link_b in the three
    # pushes (link_b's features near the pivot inside link_a's box). With the arm held
    # after the retract (session 18) the lag was 2.05 deg.
    assert abs(q - q_true) <= math.radians(1.5), (math.degrees(q), math.degrees(q_true))
