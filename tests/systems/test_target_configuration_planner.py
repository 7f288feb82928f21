"""System tests of the TargetConfigurationPlanner: fixed inputs, stepped in time."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from perception.evidence import PushCommand
from systems.target_configuration_planner import (
    PlannerStatus,
    TargetConfigurationPlanner,
    TargetPlannerConfig,
)
from tests.planning.test_target_mpc import door_model


@pytest.fixture(scope="module")
def door():
    return door_model()


def _setup(door, target="hinge=60deg", **kwargs):
    config = TargetPlannerConfig(**kwargs)
    dut = TargetConfigurationPlanner(door, target, config=config)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    return dut, simulator, context


def _same(a, b) -> bool:
    """Output values are copies: compare push commands by their fields."""
    return (
        isinstance(a, PushCommand)
        and isinstance(b, PushCommand)
        and np.array_equal(a.contact_point_W, b.contact_point_W)
        and np.array_equal(a.direction_W, b.direction_W)
        and a.distance == b.distance
    )


def _outputs(dut, context):
    return (
        dut.GetOutputPort("command").Eval(context),
        dut.GetOutputPort("status").Eval(context),
    )


def test_ports_and_target(door):
    dut = TargetConfigurationPlanner(door, "hinge=60deg")
    assert [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())] == [
        "q_estimate",
        "done",
        "model",
        "scene_points",
        "observation",
    ]
    assert [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())] == [
        "command",
        "status",
    ]
    assert dut.target == {"hinge": pytest.approx(math.radians(60))}
    assert dut.joint_names == ("hinge",)


def test_waits_for_an_estimate(door):
    dut, simulator, context = _setup(door)
    dut.GetInputPort("done").FixValue(context, False)
    simulator.Initialize()
    simulator.AdvanceTo(0.2)
    command, status = _outputs(dut, context)
    assert command is None
    assert status.status == "waiting" and "not connected" in status.message
    dut.GetInputPort("q_estimate").FixValue(context, None)
    simulator.AdvanceTo(0.3)
    assert _outputs(dut, context)[1].message == "no configuration estimate yet"
    dut.GetInputPort("q_estimate").FixValue(context, {"hinge": float("nan")})
    simulator.AdvanceTo(0.4)
    assert "expected a finite value" in _outputs(dut, context)[1].message
    dut.GetInputPort("q_estimate").FixValue(context, {"lid": 0.0})
    simulator.AdvanceTo(0.5)
    assert "no joint 'lid'" in _outputs(dut, context)[1].message
    assert _outputs(dut, context)[1].status == "waiting"


def test_one_push_per_interaction_and_replanning(door):
    dut, simulator, context = _setup(door, replan_delay=0.5, min_wait=0.2)
    q_port = dut.GetInputPort("q_estimate")
    done_port = dut.GetInputPort("done")
    q_port.FixValue(context, {"hinge": 0.0})
    done_port.FixValue(context, False)
    simulator.Initialize()
    first, status = _outputs(dut, context)
    assert isinstance(first, PushCommand) and first.action == "target_mpc"
    assert isinstance(status, PlannerStatus)
    assert status.status == "moving" and status.pushes == 1
    assert status.plan.joint == "hinge"
    # While the controller is busy the command stays the same.
    simulator.AdvanceTo(1.0)
    assert _same(_outputs(dut, context)[0], first)
    # The push moved the door by 60 % of the prediction; the controller reports done.
    q1 = 0.6 * status.plan.unit_motion
    q_port.FixValue(context, {"hinge": q1})
    done_port.FixValue(context, True)
    simulator.AdvanceTo(1.3)  # within replan_delay: nothing new yet
    assert _same(_outputs(dut, context)[0], first)
    simulator.AdvanceTo(1.7)
    second, status = _outputs(dut, context)
    assert isinstance(second, PushCommand) and not _same(second, first)
    assert status.pushes == 2
    assert status.efficiency["hinge"] == pytest.approx(0.6, rel=1e-6)
    assert status.plan.q["hinge"] == pytest.approx(q1)
    # done still True from the last push: counts only after min_wait, then re-plans.
    q_port.FixValue(context, {"hinge": math.radians(59.5)})
    simulator.AdvanceTo(1.8)
    assert _same(_outputs(dut, context)[0], second)
    simulator.AdvanceTo(2.6)
    command, status = _outputs(dut, context)
    assert command is None
    assert status.status == "reached" and status.pushes == 2
    assert dut.get_state(context).phase == "finished"


def test_observation_says_whether_a_stall_teaches_anything(door):
    """A push after which the joint did not move: with the estimator's observation saying
    the joint was re-perceived (nothing moved), the next push on that side is extended by
    the travel it showed free; saying it was not (too few features), failing, or older
    than the push, only the stall counts; unconnected, the estimate counts as observed."""

    def second_push(observation):
        dut, simulator, context = _setup(door, replan_delay=0.5, min_wait=0.2)
        dut.GetInputPort("q_estimate").FixValue(context, {"hinge": 0.0})
        done = dut.GetInputPort("done")
        done.FixValue(context, False)
        simulator.Initialize()
        first = _outputs(dut, context)[0]
        simulator.AdvanceTo(1.0)
        if observation is not None:
            dut.GetInputPort("observation").FixValue(context, observation)
        done.FixValue(context, True)
        simulator.AdvanceTo(1.7)
        command, status = _outputs(dut, context)
        return first, command, dut.get_state(context).mpc

    def obs(t, observed, status="observed"):
        details = {"hinge": {"observed": observed, "features": 40 if observed else 2}}
        return SimpleNamespace(t=t, status=status, details=details)

    first, command, mpc = second_push(obs(1.0, True))
    assert mpc.stalls["hinge"] == 1 and mpc.slack["hinge"] > 0
    assert command.distance > first.distance and mpc.efficiency == {}
    for observation in (obs(1.0, False), obs(1.0, True, status="failed"), obs(-1.0, True)):
        _, command, mpc = second_push(observation)
        assert mpc.stalls["hinge"] == 1 and not mpc.slack and mpc.efficiency == {}
    _, command, mpc = second_push(None)
    assert mpc.stalls["hinge"] == 1 and mpc.slack["hinge"] > 0


def test_scene_points_move_the_contact_to_the_first_surface(door):
    """A surface standing 3 cm in front of the model's contact point (a handle), seen in
    the scene points, is where the push starts; farther than the look-ahead, or nothing
    on the input, and the contact point stays. (The contact choice's own path test, which
    would push elsewhere, is off: ``path_look_ahead`` 0.)"""
    from planning.target_mpc import TargetMpcConfig

    touch = dict(
        touch_radius_m=0.018, touch_look_ahead_m=0.06, mpc=TargetMpcConfig(path_look_ahead=0.0)
    )
    dut, simulator, context = _setup(door, **touch)
    dut.GetInputPort("q_estimate").FixValue(context, {"hinge": 0.0})
    dut.GetInputPort("done").FixValue(context, False)
    simulator.Initialize()
    plain = _outputs(dut, context)[0]
    c, d = plain.contact_point_W, plain.direction_W
    handle = c - 0.03 * d + np.array([[0, 0, 0], [0.002, 0, 0], [0, 0.002, 0], [0, 0, 0.002]])
    for points, shift in ((handle, 0.03), (c - 0.09 * d + 0 * handle, 0.0), (None, 0.0)):
        dut, simulator, context = _setup(door, **touch)
        dut.GetInputPort("q_estimate").FixValue(context, {"hinge": 0.0})
        dut.GetInputPort("done").FixValue(context, False)
        dut.GetInputPort("scene_points").FixValue(context, points)
        simulator.Initialize()
        command, status = _outputs(dut, context)
        moved = float((c - command.contact_point_W) @ d)
        assert moved == pytest.approx(shift, abs=0.0025), points
        np.testing.assert_allclose(command.direction_W, d)
        assert _same(status.plan.command, command)
    with pytest.raises(ValueError, match="touch_radius_m"):
        TargetPlannerConfig(touch_radius_m=0.0)
    with pytest.raises(ValueError, match="touch_look_ahead_m"):
        TargetPlannerConfig(touch_look_ahead_m=-0.1)


def test_scene_points_steer_the_contact_away_from_what_the_rod_would_meet(door):
    """A bar 3 cm in front of the planned contact and 2.8 cm above it (where the rod above
    the fingertip passes): the planner pushes elsewhere on the leaf."""
    from planning.target_mpc import TargetMpcConfig, _meets_first

    dut, simulator, context = _setup(door)
    dut.GetInputPort("q_estimate").FixValue(context, {"hinge": 0.0})
    dut.GetInputPort("done").FixValue(context, False)
    simulator.Initialize()
    plain = _outputs(dut, context)[0]
    c, d = plain.contact_point_W, plain.direction_W
    side = np.cross([0.0, 0.0, 1.0], d)
    bar = np.array(
        [
            c - 0.03 * d + 0.028 * np.array([0, 0, 1.0]) + s * side
            for s in (-0.02, -0.01, 0, 0.01, 0.02)
        ]
    )
    dut, simulator, context = _setup(door)
    dut.GetInputPort("q_estimate").FixValue(context, {"hinge": 0.0})
    dut.GetInputPort("done").FixValue(context, False)
    dut.GetInputPort("scene_points").FixValue(context, bar)
    simulator.Initialize()
    command, status = _outputs(dut, context)
    config = TargetMpcConfig()
    assert _meets_first(c[None], d[None], bar, config)[0]
    assert not _meets_first(command.contact_point_W[None], command.direction_W[None], bar, config)[
        0
    ]
    assert np.linalg.norm(command.contact_point_W - c) > 0.01
    assert "fingertip path meets another surface first" in status.plan.contact.rejected


def test_vector_estimate_and_budget(door):
    dut, simulator, context = _setup(door, budget=1, replan_delay=0.1, min_wait=0.1)
    dut.GetInputPort("q_estimate").FixValue(context, np.array([0.0]))
    dut.GetInputPort("done").FixValue(context, True)
    simulator.Initialize()
    command, status = _outputs(dut, context)
    assert isinstance(command, PushCommand) and status.status == "moving"
    dut.GetInputPort("q_estimate").FixValue(context, np.array([0.1]))
    simulator.AdvanceTo(1.0)
    command, status = _outputs(dut, context)
    assert command is None
    assert status.status == "budget spent" and status.pushes == 1
    # A vector of the wrong length is a normal "waiting" state, not an exception.
    dut, simulator, context = _setup(door)
    dut.GetInputPort("q_estimate").FixValue(context, np.array([0.0, 1.0]))
    simulator.Initialize()
    assert "expected 1 values" in _outputs(dut, context)[1].message


def test_infeasible_target_is_reported(door):
    # Opening the door further with a reach that cannot get to the leaf.
    from planning.target_mpc import TargetMpcConfig

    dut, simulator, context = _setup(door, mpc=TargetMpcConfig(max_reach=0.45))
    dut.GetInputPort("q_estimate").FixValue(context, {"hinge": 0.0})
    simulator.Initialize()
    command, status = _outputs(dut, context)
    assert command is None
    assert status.status == "infeasible" and "reach" in status.message


def test_revised_model_on_the_input(door):
    longer = door_model(length=0.2)
    dut, simulator, context = _setup(door)
    dut.GetInputPort("q_estimate").FixValue(context, {"hinge": 0.0})
    dut.GetInputPort("model").FixValue(context, longer)
    simulator.Initialize()
    _, status = _outputs(dut, context)
    assert status.plan.contact.gain == pytest.approx(0.195, abs=0.005)


def test_bad_construction(door):
    with pytest.raises(ValueError, match=r"no joint 'lid'.*\['hinge'\]"):
        TargetConfigurationPlanner(door, "lid=20deg")
    with pytest.raises(ValueError, match="outside the observed range"):
        TargetConfigurationPlanner(door, "hinge=150deg")
    with pytest.raises(ValueError, match="unknown unit"):
        TargetConfigurationPlanner(door, "hinge=2 lightyears")
    with pytest.raises(ValueError, match="model"):
        TargetConfigurationPlanner(object(), "hinge=20deg")
    with pytest.raises(ValueError, match="budget"):
        TargetPlannerConfig(budget=-2)


@pytest.mark.slow
def test_in_the_station_with_the_push_controller():
    """The planner wired to the real PushController in the station (about a minute).

    The estimate comes from a test-only system that reads the door's true hinge angle from
    the plant's body poses (perception is not in this loop), and the model is the catalog
    door parsed into its own plant (a stand-in for the discovered model).
    """
    from pydrake.common.value import AbstractValue
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder, LeafSystem

    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
    from diagrams.station import MakeStation
    from planning.target_mpc import TargetModel
    from systems.push_controller import PushController

    station = MakeStation(
        Scenario(
            objects=[ObjectPlacement(name="office_door")],
            camera=CameraConfig(width=64, height=48, fps=1.0),
        )
    )
    obj, instances = next(iter(station.objects.values()))
    plant = station.plant
    frame = plant.GetBodyByName("door_frame").index()
    panel = plant.GetBodyByName("door_panel").index()
    context0 = plant.CreateDefaultContext()
    R0 = (
        plant.EvalBodyPoseInWorld(context0, plant.get_body(frame)).rotation().inverse()
        @ plant.EvalBodyPoseInWorld(context0, plant.get_body(panel)).rotation()
    )

    class HingeAngle(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareAbstractInputPort(
                "body_poses", plant.get_body_poses_output_port().Allocate()
            )
            self.DeclareAbstractOutputPort("q", lambda: AbstractValue.Make(object()), self._calc)

        def _calc(self, context, output):
            poses = self.get_input_port(0).Eval(context)
            R = poses[int(frame)].rotation().inverse() @ poses[int(panel)].rotation()
            rel = (R0.inverse() @ R).matrix()
            output.set_value({"door_hinge": math.atan2(rel[1, 0], rel[0, 0])})

    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    controller = builder.AddSystem(PushController(plant, station.arm))
    model_builder = DiagramBuilder()
    model_plant, model_sg = AddMultibodyPlantSceneGraph(model_builder, 0.0)
    obj.add_to_plant(model_plant)
    model_plant.Finalize()
    truth = obj.ground_truth(plant, context0, instances)
    ranges = {j.name: (j.lower, j.upper) for j in truth.joints if j.name == "door_hinge"}
    model = TargetModel(model_plant, scene_graph=model_sg, joint_ranges=ranges)
    planner = builder.AddSystem(
        TargetConfigurationPlanner(model, "door_hinge=35deg", config=TargetPlannerConfig(budget=6))
    )
    hinge = builder.AddSystem(HingeAngle())
    sd = station.diagram
    builder.Connect(sd.GetOutputPort("arm.state"), controller.GetInputPort("arm.state"))
    builder.Connect(controller.GetOutputPort("torque"), sd.GetInputPort("arm.torque"))
    builder.Connect(planner.GetOutputPort("command"), controller.GetInputPort("command"))
    builder.Connect(controller.GetOutputPort("done"), planner.GetInputPort("done"))
    builder.Connect(sd.GetOutputPort("plant.body_poses"), hinge.get_input_port(0))
    builder.Connect(hinge.GetOutputPort("q"), planner.GetInputPort("q_estimate"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    planner_context = planner.GetMyContextFromRoot(context)
    simulator.Initialize()
    status = planner.GetOutputPort("status").Eval(planner_context)
    while context.get_time() < 60.0 and status.status in ("waiting", "moving"):
        simulator.AdvanceTo(context.get_time() + 1.0)
        status = planner.GetOutputPort("status").Eval(planner_context)
    assert status.status == "reached", status.message
    assert 1 <= status.pushes <= 4
    plant_context = plant.GetMyContextFromRoot(context)
    final = obj.ground_truth(plant, plant_context, instances)
    q = next(j.q for j in final.joints if j.name == "door_hinge")
    assert abs(q - math.radians(35.0)) <= math.radians(2.0)
