"""System tests of systems/object_model_builder.py with fixed input ports."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint

from perception.evidence import KinematicModel
from perception.kinematics import estimate_kinematic_structure
from perception.object_model import joint_name, link_name
from systems.object_model_builder import ObjectModelBuilder, add_object_model_to_plant
from tests.perception.test_kinematics import cabinet_scene


@pytest.fixture(scope="module")
def model():
    rng = np.random.default_rng(0)
    m = estimate_kinematic_structure(cabinet_scene(rng, background=False, num_frames=30).motions)
    assert m.ok, m.message
    return m


def test_sdf_output_loads(model):
    dut = ObjectModelBuilder(name="cabinet")
    assert [dut.get_output_port(i).get_name() for i in range(2)] == ["sdf", "message"]
    context = dut.CreateDefaultContext()
    dut.get_input_port(0).FixValue(context, model)
    sdf = dut.GetOutputPort("sdf").Eval(context)
    assert dut.GetOutputPort("message").Eval(context) == ""
    plant = MultibodyPlant(0.0)
    (instance,) = Parser(plant).AddModelsFromString(sdf, "sdf")
    plant.Finalize()
    door = [j for j in model.joints if j.type == "revolute"][0]
    joint = plant.GetJointByName(joint_name(door.parent, door.child), instance)
    assert isinstance(joint, RevoluteJoint)
    np.testing.assert_allclose(joint.revolute_axis(), door.axis, atol=1e-9)


def test_not_ok_model_gives_empty_sdf_and_a_message():
    dut = ObjectModelBuilder()
    context = dut.CreateDefaultContext()
    assert dut.GetOutputPort("sdf").Eval(context) == ""
    assert dut.GetOutputPort("message").Eval(context) == "kinematic_model is not connected"
    dut.get_input_port(0).FixValue(
        context, KinematicModel(bodies=(), joints=(), ok=False, message="nothing moved")
    )
    assert dut.GetOutputPort("sdf").Eval(context) == ""
    assert dut.GetOutputPort("message").Eval(context) == "nothing moved"


def test_add_to_plant_places_the_model_and_renames(model):
    X_WM = RigidTransform([0.6, 0.0, 0.1]).GetAsMatrix4()
    dut = ObjectModelBuilder(name="cabinet", X_WM=X_WM)
    plant = MultibodyPlant(0.0)
    first = dut.add_to_plant(plant, model)
    second = add_object_model_to_plant(plant, model, name="cabinet", X_WM=X_WM)
    assert len(first) == 1 and len(second) == 1 and first[0] != second[0]
    plant.Finalize()
    context = plant.CreateDefaultContext()
    root = plant.GetBodyByName(link_name(model.root), first[0])
    np.testing.assert_allclose(
        plant.EvalBodyPoseInWorld(context, root).GetAsMatrix4(), X_WM, atol=1e-9
    )
    with pytest.raises(ValueError, match="not finalized"):
        dut.add_to_plant(plant, model)
    with pytest.raises(ValueError, match="X_WM"):
        ObjectModelBuilder(X_WM=np.eye(3))


def test_in_a_diagram_after_the_structure_estimator():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from systems.kinematic_structure_estimator import KinematicStructureEstimator

    rng = np.random.default_rng(3)
    motions = cabinet_scene(rng, background=False, num_frames=30).motions
    builder = DiagramBuilder()
    estimator = builder.AddNamedSystem("estimator", KinematicStructureEstimator(period=0.1))
    writer = builder.AddNamedSystem("writer", ObjectModelBuilder(name="cabinet"))
    builder.Connect(estimator.get_output_port(0), writer.get_input_port(0))
    builder.ExportInput(estimator.get_input_port(0), "body_motions")
    builder.ExportOutput(writer.GetOutputPort("sdf"), "sdf")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    assert diagram.GetOutputPort("sdf").Eval(context) == ""  # no evidence yet
    diagram.GetInputPort("body_motions").FixValue(context, motions)
    Simulator(diagram, context).AdvanceTo(0.05)
    sdf = diagram.GetOutputPort("sdf").Eval(context)
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(sdf, "sdf")
    plant.Finalize()
    assert plant.num_positions() == 2  # the door's hinge and the drawer's slide
