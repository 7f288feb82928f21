"""System tests of the ShapeMotionEstimator LeafSystem (fixed input ports)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from perception import synthetic
from perception.evidence import BodyMotions, Segmentation
from systems.shape_motion_estimator import ShapeMotionEstimator


def _sequence():
    rng = np.random.default_rng(3)
    scene = synthetic.door_scene(rng, features_per_body=60)
    motion = synthetic.random_motion(scene, rng, num_frames=20, revolute_amplitude=(0.5, 0.7))
    return synthetic.generate(
        scene, motion, synthetic.default_camera(), rng, noise_px=0.5, depth_noise_m=0.001
    )


def test_ports_and_output():
    seq = _sequence()
    dut = ShapeMotionEstimator(mode="rgbd")
    assert dut.num_input_ports() == 2 and dut.num_output_ports() == 1
    assert dut.GetInputPort("tracks") and dut.GetInputPort("segmentation")
    context = dut.CreateDefaultContext()
    # Unconnected: no bodies, not an error.
    empty = dut.GetOutputPort("body_motions").Eval(context)
    assert isinstance(empty, BodyMotions) and empty.bodies == ()
    seg = Segmentation(feature_ids=seq.tracks.ids, labels=seq.labels, num_bodies=2)
    dut.GetInputPort("tracks").FixValue(context, AbstractValue.Make(seq.tracks))
    dut.GetInputPort("segmentation").FixValue(context, AbstractValue.Make(seg))
    out = dut.GetOutputPort("body_motions").Eval(context)
    assert out.mode == "rgbd" and len(out.bodies) == 2
    assert all(b.ok for b in out.bodies)
    truth = seq.body_poses_C[1] @ np.linalg.inv(seq.body_poses_C[1, 0])
    np.testing.assert_allclose(out.bodies[1].poses[-1, :3, :3], truth[-1, :3, :3], atol=0.01)


def test_mismatched_inputs_are_reported_on_the_output():
    seq = _sequence()
    dut = ShapeMotionEstimator(mode="monocular")
    context = dut.CreateDefaultContext()
    foreign = Segmentation(feature_ids=seq.tracks.ids + 5000, labels=seq.labels, num_bodies=2)
    dut.GetInputPort("tracks").FixValue(context, AbstractValue.Make(seq.tracks))
    dut.GetInputPort("segmentation").FixValue(context, AbstractValue.Make(foreign))
    out = dut.GetOutputPort("body_motions").Eval(context)
    assert len(out.bodies) == 2
    assert all(not b.ok and "not in tracks.ids" in b.message for b in out.bodies)
    assert out.bodies[0].poses.shape == (20, 4, 4)


def test_constructor_validation():
    with pytest.raises(ValueError, match="mode"):
        ShapeMotionEstimator(mode="lidar")
    with pytest.raises(ValueError, match="config"):
        ShapeMotionEstimator(config=None)
