"""System tests of the RigidBodySegmenter LeafSystem (fixed input ports)."""

import numpy as np
import pytest

from perception import synthetic
from perception.evidence import FeatureTracks, Segmentation
from perception.predictors import relative_motion
from perception.segmentation import DEFAULT_PREDICTORS, SegmentationConfig
from systems.rigid_body_segmenter import RigidBodySegmenter
from tests.perception.test_segmentation import _door_sequence

CAMERA_POSITION = np.array([0.6, -0.8, 0.75])


def _visible_box(size, centre, num, rng):
    pts = synthetic.box_points(size, 8 * num, rng)
    normal = np.where(np.isclose(np.abs(pts), np.asarray(size) / 2.0), np.sign(pts), 0.0)
    facing = ((CAMERA_POSITION - (pts + centre)) * normal).sum(axis=1) > 0.0
    return (pts[facing] + centre)[:num]


def _tracks(seed=0, num=50, frames=30):
    """Two boxes: one at rest, one pushed (translated and turned)."""
    rng = np.random.default_rng(seed)
    bodies = (
        synthetic.SyntheticBody(
            name="rest", points_W=_visible_box((0.16, 0.12, 0.1), [0.45, 0.0, 0.05], num, rng)
        ),
        synthetic.SyntheticBody(
            name="pushed", points_W=_visible_box((0.14, 0.14, 0.12), [0.75, 0.05, 0.06], num, rng)
        ),
    )
    scene = synthetic.SyntheticScene(
        bodies=bodies,
        joints=(synthetic.SyntheticJoint(name="free", type="free", parent=-1, child=1),),
    )
    motion = synthetic.random_motion(
        scene, rng, num_frames=frames, free_translation=(0.05, 0.08), free_rotation=(0.3, 0.5)
    )
    seq = synthetic.generate(scene, motion, synthetic.default_camera(), rng, noise_px=0.5)
    return seq


def test_ports():
    dut = RigidBodySegmenter()
    assert dut.num_input_ports() == 2 and dut.num_output_ports() == 1
    assert dut.get_input_port(0).get_name() == "tracks"
    assert dut.get_input_port(1).get_name() == "prior_bodies"
    assert dut.get_output_port(0).get_name() == "segmentation"


def test_prior_bodies_keep_a_nudged_door_apart_from_its_frame():
    """The door turned 1.7 deg merges with its frame; given the two bodies of an earlier
    model (world points), it stays apart. The prior is optional; a wrong value is a
    state on the output."""
    seq = _door_sequence(11, turn=0.03)
    truth = seq.labels.copy()

    def labels_given(tracks, *, rng=None):
        return (truth[:, None] == truth[None, :]).astype(float)

    dut = RigidBodySegmenter(
        predictors=(labels_given,),
        baseline=(),
        config=SegmentationConfig(rigid_merge=True, rigid_merge_reassign_passes=0),
    )
    context = dut.CreateDefaultContext()
    dut.get_input_port(0).FixValue(context, seq.tracks)
    assert dut.get_output_port(0).Eval(context).num_bodies == 1
    X = np.asarray(seq.tracks.X_WC)
    p_W = seq.tracks.xyz[:, 0] @ X[:3, :3].T + X[:3, 3]
    dut.get_input_port(1).FixValue(context, {0: p_W[truth == 0], 1: p_W[truth == 1]})
    seg = dut.get_output_port(0).Eval(context)
    assert seg.ok and seg.num_bodies == 2
    dut.get_input_port(1).FixValue(context, [p_W])
    bad = dut.get_output_port(0).Eval(context)
    assert not bad.ok and "prior_bodies" in bad.message


def test_unconnected_input_reports_not_ok():
    dut = RigidBodySegmenter()
    context = dut.CreateDefaultContext()
    seg = dut.get_output_port(0).Eval(context)
    assert isinstance(seg, Segmentation)
    assert not seg.ok and seg.num_bodies == 0
    assert "not connected" in seg.message


def test_segments_fixed_tracks():
    seq = _tracks()
    dut = RigidBodySegmenter()
    context = dut.CreateDefaultContext()
    dut.get_input_port(0).FixValue(context, seq.tracks)
    seg = dut.get_output_port(0).Eval(context)
    assert seg.ok, seg.message
    assert seg.num_bodies == 2
    assert np.array_equal(seg.feature_ids, seq.tracks.ids)
    for body in range(2):
        truth = seq.labels[seg.labels == body]
        assert np.mean(truth == np.bincount(truth).argmax()) > 0.95


def test_too_little_evidence_is_a_state_not_an_exception():
    seq = _tracks()
    small = seq.tracks.subset(np.arange(5))  # fewer than 8 features
    dut = RigidBodySegmenter()
    context = dut.CreateDefaultContext()
    dut.get_input_port(0).FixValue(context, small)
    seg = dut.get_output_port(0).Eval(context)
    assert not seg.ok
    assert np.all(seg.labels == -1) and np.array_equal(seg.feature_ids, small.ids)
    assert "at least 8 features" in seg.message
    # Empty tracks (the tracker's output before the first frame).
    empty = FeatureTracks(
        ids=np.zeros(0, np.int64),
        uv=np.zeros((0, 0, 2)),
        valid=np.zeros((0, 0), bool),
        colors=np.zeros((0, 0, 3), np.uint8),
        t=np.zeros(0),
        K=np.eye(3),
        image_size=(640, 480),
    )
    dut.get_input_port(0).FixValue(context, empty)
    assert not dut.get_output_port(0).Eval(context).ok


def test_output_is_cached_until_the_tracks_change():
    calls = []

    def counting_relative_motion(tracks, *, rng=None):
        calls.append(1)
        return relative_motion(tracks)

    predictors = (counting_relative_motion, *DEFAULT_PREDICTORS[1:])
    dut = RigidBodySegmenter(predictors=predictors)
    context = dut.CreateDefaultContext()
    seq = _tracks(seed=1)
    dut.get_input_port(0).FixValue(context, seq.tracks)
    first = dut.get_output_port(0).Eval(context)
    second = dut.get_output_port(0).Eval(context)
    assert len(calls) == 1
    assert np.array_equal(first.labels, second.labels)
    dut.get_input_port(0).FixValue(context, seq.tracks.subset(np.arange(60)))
    dut.get_output_port(0).Eval(context)
    assert len(calls) == 2


def test_bad_construction_is_refused():
    with pytest.raises(ValueError, match="config"):
        RigidBodySegmenter(config="fast")
    with pytest.raises(ValueError, match="predictors"):
        RigidBodySegmenter(predictors=(3,))
    assert RigidBodySegmenter(config=SegmentationConfig(min_cluster_size=10)) is not None
