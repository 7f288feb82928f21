"""System tests of systems/kinematic_structure_estimator.py with fixed input ports."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from perception.evidence import BodyMotions, KinematicModel
from systems.kinematic_structure_estimator import KinematicStructureEstimator
from tests.perception.test_kinematics import cabinet_scene


def shifted(motions: BodyMotions, t0: float) -> BodyMotions:
    """The same evidence as if recorded starting at time ``t0``."""
    return dataclasses.replace(motions, t=motions.t - motions.t[0] + t0)


def joint_types(model: KinematicModel) -> dict:
    return {j.child: j.type for j in model.joints}


def test_ports_and_initial_state():
    dut = KinematicStructureEstimator()
    assert dut.get_input_port(0).get_name() == "body_motions"
    assert dut.get_output_port(0).get_name() == "kinematic_model"
    context = dut.CreateDefaultContext()
    model = dut.get_output_port(0).Eval(context)
    assert isinstance(model, KinematicModel) and not model.ok
    assert "no body motions" in model.message
    with pytest.raises(ValueError, match="period"):
        KinematicStructureEstimator(period=0.0)
    with pytest.raises(ValueError, match="config"):
        KinematicStructureEstimator(config="fast")


def test_accumulates_interactions_on_new_body_motions():
    rng = np.random.default_rng(0)
    first = cabinet_scene(rng, background=False, drawer=0.0, num_frames=30).motions
    second = shifted(cabinet_scene(rng, background=False, door=0.0, num_frames=30).motions, 5.0)
    dut = KinematicStructureEstimator(period=0.1)
    context = dut.CreateDefaultContext()
    port = dut.get_input_port(0)
    port.FixValue(context, first)
    sim = Simulator(dut, context)
    sim.AdvanceTo(0.05)
    model = dut.get_output_port(0).Eval(context)
    assert model.ok, model.message
    assert joint_types(model)[2] == "revolute"
    assert dut.num_interactions(context) == 1
    # The same evidence again (e.g. recomputed upstream) is not counted twice.
    port.FixValue(context, first)
    sim.AdvanceTo(0.25)
    assert dut.num_interactions(context) == 1
    # A new interaction: the drawer moves, the door does not; both joints are kept.
    port.FixValue(context, second)
    sim.AdvanceTo(0.45)
    model = dut.get_output_port(0).Eval(context)
    types = joint_types(model)
    assert types[2] == "revolute" and types[3] == "prismatic", model.message
    assert dut.num_interactions(context) == 2


def test_tests_the_model_so_far_against_a_push_that_barely_moved_a_joint():
    """The door opened 50 deg, then nudged 5 deg (a free fit calls that "disconnected"):
    the estimator hands the model so far to the structure estimate, whose hinge explains
    the nudge, and the door stays revolute."""
    rng = np.random.default_rng(6)
    first = cabinet_scene(rng, background=False, drawer=0.0).motions
    nudge = shifted(cabinet_scene(rng, background=False, drawer=0.0, door=0.1).motions, 5.0)
    dut = KinematicStructureEstimator(period=0.1)
    context = dut.CreateDefaultContext()
    sim = Simulator(dut, context)
    dut.get_input_port(0).FixValue(context, first)
    sim.AdvanceTo(0.05)
    dut.get_input_port(0).FixValue(context, nudge)
    sim.AdvanceTo(0.25)
    model = dut.get_output_port(0).Eval(context)
    assert dut.num_interactions(context) == 2
    assert joint_types(model)[2] == "revolute", model.message
    assert "explains this push" in model.message


def test_growing_interaction_replaces_its_own_contribution():
    rng = np.random.default_rng(1)
    full = cabinet_scene(rng, background=False, drawer=0.0, num_frames=30).motions
    partial = dataclasses.replace(
        full,
        t=full.t[:3],
        bodies=tuple(dataclasses.replace(b, poses=b.poses[:3]) for b in full.bodies),
    )
    dut = KinematicStructureEstimator(period=0.1)
    context = dut.CreateDefaultContext()
    dut.get_input_port(0).FixValue(context, partial)
    sim = Simulator(dut, context)
    sim.AdvanceTo(0.05)
    dut.get_input_port(0).FixValue(context, full)
    sim.AdvanceTo(0.15)
    model = dut.get_output_port(0).Eval(context)
    assert dut.num_interactions(context) == 1
    assert joint_types(model)[2] == "revolute"


def test_too_little_evidence_is_reported_not_raised():
    rng = np.random.default_rng(2)
    still = cabinet_scene(rng, background=False, door=0.0, drawer=0.0, num_frames=20).motions
    dut = KinematicStructureEstimator()
    context = dut.CreateDefaultContext()
    dut.get_input_port(0).FixValue(context, still)
    Simulator(dut, context).AdvanceTo(0.05)
    model = dut.get_output_port(0).Eval(context)
    assert not model.ok and "nothing moved" in model.message
    # Unconnected input: nothing happens, no exception.
    context2 = dut.CreateDefaultContext()
    Simulator(dut, context2).AdvanceTo(0.05)
    assert not dut.get_output_port(0).Eval(context2).ok
