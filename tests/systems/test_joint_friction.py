"""JointStiction: a pendulum held by dry friction below its limit, sliding above it."""

import math

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from systems.joint_friction import (
    STICK_DEFLECTION,
    JointStiction,
    StictionJoint,
    stiction_gains,
)

STEP = 0.002
MASS, ARM = 0.2, 0.09  # kg, m: a laptop screen's centre of mass 9 cm from its hinge
GRAVITY_TORQUE = MASS * 9.81 * ARM  # horizontal pendulum, N m


def _pendulum(tau_max: float | None, q0: float):
    """A point-mass pendulum about the world y axis, q = 0 horizontal."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(STEP))
    inertia = SpatialInertia.SolidSphereWithMass(MASS, 0.005).Shift(np.array([-ARM, 0, 0]))
    body = plant.AddRigidBody("bob", inertia)
    joint = plant.AddJoint(
        RevoluteJoint("hinge", plant.world_frame(), body.body_frame(), [0, 1, 0], damping=0.0)
    )
    plant.Finalize()
    if tau_max is not None:
        stiffness, damping = stiction_gains(
            tau_max=tau_max,
            inertia=MASS * ARM**2,
            period=STEP,
            deflection=STICK_DEFLECTION["revolute"],
        )
        friction = builder.AddSystem(
            JointStiction(
                num_positions=1,
                num_velocities=1,
                joints=[
                    StictionJoint(
                        position_index=0,
                        velocity_index=0,
                        tau_max=tau_max,
                        stiffness=stiffness,
                        damping=damping,
                    )
                ],
                period=STEP,
            )
        )
        builder.Connect(plant.get_state_output_port(), friction.get_input_port())
        builder.Connect(
            friction.get_output_port(), plant.get_applied_generalized_force_input_port()
        )
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    joint.set_angle(plant.GetMyMutableContextFromRoot(context), q0)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    return simulator, lambda: joint.get_angle(plant.GetMyContextFromRoot(context))


def test_holds_below_its_limit_and_deflects_a_fraction_of_a_degree():
    simulator, angle = _pendulum(1.5 * GRAVITY_TORQUE, q0=0.0)
    simulator.AdvanceTo(2.0)
    assert abs(angle()) < math.radians(0.5)  # the sudden load may slip it once
    held = angle()
    simulator.AdvanceTo(4.0)
    assert angle() == pytest.approx(held, abs=1e-6)  # no creep


def test_slides_above_its_limit_and_falls_like_without_it():
    simulator, angle = _pendulum(0.5 * GRAVITY_TORQUE, q0=0.0)
    simulator.AdvanceTo(0.3)
    with_friction = angle()
    free, free_angle = _pendulum(None, q0=0.0)
    free.AdvanceTo(0.3)
    # Gravity about +y swings the bob down: q grows. Half the torque is left.
    assert with_friction > math.radians(5)
    assert with_friction < free_angle()


def test_gains_are_stable_for_a_light_joint():
    stiffness, damping = stiction_gains(tau_max=1.0, inertia=1e-5, period=STEP, deflection=1e-3)
    assert math.sqrt(stiffness / 1e-5) * STEP <= 0.3 + 1e-9
    assert damping * STEP / 1e-5 <= 0.5 + 1e-9


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(tau_max=0.0, inertia=1.0, period=STEP, deflection=1e-3), "tau_max"),
        (dict(tau_max=1.0, inertia=math.nan, period=STEP, deflection=1e-3), "inertia"),
    ],
)
def test_bad_gains_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        stiction_gains(**kwargs)


def test_bad_joints_are_refused():
    good = StictionJoint(position_index=0, velocity_index=0, tau_max=1, stiffness=1, damping=0)
    with pytest.raises(ValueError, match="joints"):
        JointStiction(num_positions=1, num_velocities=1, joints=[], period=STEP)
    with pytest.raises(ValueError, match="joints"):
        JointStiction(num_positions=1, num_velocities=1, joints=[good, good], period=STEP)
    with pytest.raises(ValueError, match="tau_max"):
        StictionJoint(position_index=0, velocity_index=0, tau_max=-1, stiffness=1, damping=0)


@pytest.mark.parametrize(
    "name, joint, value_deg",
    [
        # Without friction a screen at 70 degrees falls closed within half a second.
        ("laptop", "laptop_hinge", 70.0),
        # ... and an upright stapler's arm opened 50 degrees springs back to its rest.
        ("stapler_upright", "stapler_hinge", 50.0),
    ],
)
def test_station_joints_with_friction_stay_where_they_are_left(name, joint, value_deg):
    from diagrams.scenario import ObjectPlacement, Scenario
    from diagrams.station import MakeStation, arm_gravity_torque

    scenario = Scenario(objects=[ObjectPlacement(name=name)])
    scenario.camera.width, scenario.camera.height = 64, 48
    station = MakeStation(scenario)
    assert station.diagram.HasSubsystemNamed("joint_friction")
    context = station.diagram.CreateDefaultContext()
    plant_context = station.plant.GetMyContextFromRoot(context)
    hinge = station.plant.GetJointByName(joint)
    hinge.set_angle(plant_context, math.radians(value_deg))
    station.diagram.get_input_port(0).FixValue(
        context, arm_gravity_torque(station.plant, plant_context, station.arm)
    )
    simulator = Simulator(station.diagram, context)
    simulator.AdvanceTo(0.5)
    assert math.degrees(hinge.get_angle(plant_context)) == pytest.approx(value_deg, abs=0.3)


def test_catalog_refuses_a_bad_friction_limit():
    from diagrams.objects import get_object

    with pytest.raises(ValueError, match="hinge_friction"):
        get_object("laptop", hinge_friction=-0.1)
    laptop = get_object("laptop", screen_mass=0.4)
    # The default holds the heavier screen too: 1.5 times its largest gravity torque.
    assert laptop.joint_friction["laptop_hinge"] == pytest.approx(1.5 * 0.4 * 9.81 * 0.09)
