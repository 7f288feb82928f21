"""Tests of the evidence types: they check themselves and are immutable."""

import numpy as np
import pytest

from perception.evidence import (
    BodyMotion,
    DiscoveredBody,
    DiscoveredJoint,
    FeatureTracks,
    KinematicModel,
    PushCommand,
    Segmentation,
)


def _tracks(n=4, num_t=3, **overrides):
    uv = np.arange(n * num_t * 2, dtype=float).reshape(n, num_t, 2)
    kwargs = dict(
        ids=np.arange(n),
        uv=uv,
        valid=np.ones((n, num_t), bool),
        colors=np.zeros((n, 3), np.uint8),
        t=np.arange(num_t) / 30.0,
        K=np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
        image_size=(640, 480),
    )
    kwargs.update(overrides)
    return FeatureTracks(**kwargs)


def test_tracks_are_frozen_copies():
    uv = np.zeros((2, 3, 2))
    tracks = _tracks(n=2, uv=uv)
    uv[0, 0, 0] = 99.0
    assert tracks.uv[0, 0, 0] == 0.0
    with pytest.raises(ValueError):
        tracks.uv[0, 0, 0] = 1.0
    assert tracks.colors.shape == (2, 3, 3)
    assert tracks.subset(np.array([1])).num_features == 1
    near = _tracks(n=2, uv=uv, arm_distance_px=[3.0, np.inf])
    with pytest.raises(ValueError):
        near.arm_distance_px[0] = 1.0
    np.testing.assert_array_equal(near.subset(np.array([1])).arm_distance_px, [np.inf])
    assert tracks.subset(np.array([1])).arm_distance_px is None


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(uv=np.zeros((4, 3, 3))), "uv: expected shape"),
        (dict(ids=np.array([0, 0, 1, 2])), "ids: feature ids must be unique"),
        (dict(t=np.array([0.0, 0.0, 1.0])), "t: timestamps must be strictly increasing"),
        (dict(uv=np.full((4, 3, 2), np.nan)), "uv: positions must be finite"),
        (dict(K=np.zeros((3, 3))), "K: focal lengths must be positive"),
        (dict(image_size=(640, 0)), "image_size"),
        (dict(first_image=np.zeros((10, 10, 3), np.uint8)), "first_image: expected shape"),
        (dict(arm_distance_px=np.zeros(3)), r"arm_distance_px: expected shape \(4,\)"),
        (dict(arm_distance_px=[1.0, -1.0, 0.0, 2.0]), "arm_distance_px: expected distances"),
        (dict(arm_distance_px=[1.0, np.nan, 0.0, 2.0]), "arm_distance_px: expected distances"),
    ],
)
def test_tracks_reject_bad_fields(overrides, message):
    with pytest.raises(ValueError, match=message):
        _tracks(**overrides)


def test_segmentation_label_range():
    Segmentation(feature_ids=[1, 2, 3], labels=[0, 1, -1], num_bodies=2)
    with pytest.raises(ValueError, match="labels: expected values in"):
        Segmentation(feature_ids=[1, 2, 3], labels=[0, 2, -1], num_bodies=2)


def test_body_motion_trajectory_and_rigidity_check():
    poses = np.repeat(np.eye(4)[None], 2, axis=0)
    poses[1, :3, 3] = [1.0, 0.0, 0.0]
    motion = BodyMotion(
        body=0, feature_rows=[0, 1], points=[[0, 0, 1], [0, 1, 1]], poses=poses, scale_known=True
    )
    np.testing.assert_allclose(motion.trajectory()[:, 1], [[1, 0, 1], [1, 1, 1]])
    poses[1, :3, :3] *= 2.0
    with pytest.raises(ValueError, match="orthonormal"):
        BodyMotion(body=0, feature_rows=[0], points=[[0, 0, 1]], poses=poses, scale_known=True)


def test_joint_and_model_checks():
    body = DiscoveredBody(id=0, points=np.zeros((3, 3)), feature_ids=[1, 2, 3])
    joint = DiscoveredJoint(
        parent=-1,
        child=0,
        type="revolute",
        confidences=[0.0, 0.1, 0.9, 0.0],
        axis=[0, 0, 1],
        point=[0, 0, 0],
        q_range=[0.0, 1.0],
    )
    model = KinematicModel(bodies=(body,), joints=(joint,))
    assert model.body(0) is body
    with pytest.raises(ValueError, match="no body 5"):
        model.body(5)
    with pytest.raises(ValueError, match="unit axis"):
        DiscoveredJoint(parent=-1, child=0, type="prismatic", confidences=np.zeros(4))
    with pytest.raises(ValueError, match="joints\\[0\\].child: body 7"):
        KinematicModel(
            bodies=(body,),
            joints=(DiscoveredJoint(parent=0, child=7, type="rigid", confidences=[1, 0, 0, 0]),),
        )


def test_push_command_normalizes_and_rejects():
    cmd = PushCommand(contact_point_W=[0, 0, 0], direction_W=[3, 4, 0], distance=0.1)
    np.testing.assert_allclose(cmd.direction_W, [0.6, 0.8, 0.0])
    for bad in (dict(distance=-1.0), dict(distance=np.nan), dict(max_force=0.0)):
        kwargs = dict(contact_point_W=[0, 0, 0], direction_W=[1, 0, 0], distance=0.1) | bad
        with pytest.raises(ValueError):
            PushCommand(**kwargs)
    with pytest.raises(ValueError, match="direction_W: expected a non-zero"):
        PushCommand(contact_point_W=[0, 0, 0], direction_W=[0, 0, 0], distance=0.1)
    with pytest.raises(ValueError, match="contact_point_W"):
        PushCommand(contact_point_W=[np.nan, 0, 0], direction_W=[1, 0, 0], distance=0.1)
