"""Tests of the planar skill (thesis chapter 6) on synthetic planar objects."""

import cv2
import numpy as np
import pytest

from perception import synthetic as syn
from perception.evidence import FeatureTracks
from perception.planar import (
    PlanarConfig,
    analyze_planar,
    constant_distance_graph,
    link_angle,
    planar_relative_motion,
    rigid_transform_2d,
    target_joint_displacement,
)
from perception.tracking import FeatureTrackerCore

CAMERA = syn.top_down_camera(height_m=1.0)


def _sequence(name, seed, *, bad=0.1, lost=0.2, frames=45, background=100):
    rng = np.random.default_rng(seed)
    if name == "scissors":
        scene = syn.scissors_scene(rng, background_features=background)
    elif name == "prismatic":
        scene = syn.prismatic_pair_scene(rng, background_features=background)
    else:
        scene = syn.planar_chain_scene(name, rng, background_features=background)
    motion = syn.random_motion(scene, rng, num_frames=frames)
    return syn.generate(scene, motion, CAMERA, rng, bad_fraction=bad, lost_fraction=lost)


def test_constant_distance_graph_by_hand():
    # Features 0 and 1 move together; feature 2 moves away from both.
    uv = np.array(
        [
            [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
            [[10.0, 0.0], [11.0, 0.0], [12.0, 0.0]],
            [[0.0, 10.0], [0.0, 14.0], [0.0, 20.0]],
        ]
    )
    A = constant_distance_graph(uv, threshold_px=5.0)
    np.testing.assert_array_equal(A, [[0, 1, 0], [1, 0, 0], [0, 0, 0]])
    # Within the threshold: feature 2 changes its distance to 0 by 10 - 20 = 10.4 px max.
    assert constant_distance_graph(uv, threshold_px=20.0).all(axis=None) is not True
    with pytest.raises(ValueError, match="uv"):
        constant_distance_graph(np.full((3, 2, 2), np.nan))


def test_rigid_transform_2d_recovers_a_motion():
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 100, (20, 2))
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    Q = P @ R.T + [5.0, -3.0]
    R_hat, p_hat = rigid_transform_2d(P, Q)
    np.testing.assert_allclose(R_hat, R, atol=1e-12)
    np.testing.assert_allclose(p_hat, [5.0, -3.0], atol=1e-10)
    # Reflections are never returned.
    R_hat, _ = rigid_transform_2d(P, P * [1.0, -1.0])
    assert np.linalg.det(R_hat) == pytest.approx(1.0)


def test_relative_motion_removes_the_common_motion():
    rng = np.random.default_rng(1)
    a0 = rng.uniform(0, 50, (10, 2))
    b0 = rng.uniform(60, 100, (10, 2))
    T = 5
    ang = np.linspace(0, 0.5, T)
    uv_a = np.empty((10, T, 2))
    uv_b = np.empty((10, T, 2))
    for t in range(T):
        R = np.array([[np.cos(ang[t]), -np.sin(ang[t])], [np.sin(ang[t]), np.cos(ang[t])]])
        uv_a[:, t] = a0 @ R.T + [t, 2 * t]
        uv_b[:, t] = (b0 + [3.0 * t, 0.0]) @ R.T + [t, 2 * t]  # b slides along u in a's frame.
    R_rel, p_rel = planar_relative_motion(uv_a, uv_b)
    np.testing.assert_allclose(R_rel, np.tile(np.eye(2), (T, 1, 1)), atol=1e-9)
    np.testing.assert_allclose(p_rel, np.column_stack([3.0 * np.arange(T), np.zeros(T)]), atol=1e-9)


@pytest.mark.parametrize(
    "name,seed",
    [
        ("scissors", 0),
        ("prismatic", 1),
        ("PRPRPRP", 2),
        pytest.param("RPRPRPR", 3, marks=pytest.mark.slow),
        pytest.param("RRRRRRRR", 4, marks=pytest.mark.slow),
        pytest.param("RRPRPRRPR", 5, marks=pytest.mark.slow),
    ],
)
def test_structure_of_planar_objects_with_noise_bad_and_lost_features(name, seed):
    seq = _sequence(name, seed)
    result = analyze_planar(seq.tracks)
    assert result.model.ok and result.segmentation.ok
    match = syn.match_planar_structure(seq, result.segmentation, result.model)
    assert match.bodies_expected == seq.num_bodies  # background + links, all visible
    assert match.structure_ok, match
    assert match.joints_right == match.joints_expected
    assert match.extra_joints == 0
    model = result.model
    assert model.frame == "camera" and not model.scale_known
    # The background is the root and does not move; nothing hangs from it by a joint.
    assert match.body_map[model.root] == seq.num_bodies - 1
    for joint in model.joints:
        if joint.parent == model.root:
            assert joint.type == "disconnected"
    # Image-plane model: z = 0 everywhere; one DH row per revolute/prismatic joint.
    for body in model.bodies:
        np.testing.assert_array_equal(body.points[:, 2], 0.0)
    moving = [j for j in model.joints if j.type in ("revolute", "prismatic")]
    assert len(result.dh) == len(moving) == (1 if name in ("scissors", "prismatic") else len(name))
    # Bad features are (almost all) discarded, not given to a body.
    kept = result.segmentation.labels >= 0
    assert (seq.labels[kept] == -1).mean() < 0.02


def test_revolute_joint_point_and_angle_are_accurate():
    seq = _sequence("scissors", 7, bad=0.0, lost=0.0, background=0)
    result = analyze_planar(seq.tracks)
    match = syn.match_planar_structure(seq, result.segmentation, result.model)
    assert match.structure_ok
    assert max(match.point_errors_px) < 2.0
    (joint,) = [j for j in result.model.joints if j.type == "revolute"]
    truth = seq.joints[0]
    # Top-down camera: scene z maps to camera -z; the image-plane axis is camera +z,
    # so the perceived angle is minus the scene angle when the parent is the true parent.
    sign = 1.0 if match.body_map[joint.parent] == truth.parent else -1.0
    np.testing.assert_allclose(joint.q, -sign * truth.q, atol=0.02)


def test_prismatic_axis_and_displacement():
    seq = _sequence("prismatic", 8, bad=0.0, lost=0.0, background=0)
    result = analyze_planar(seq.tracks)
    match = syn.match_planar_structure(seq, result.segmentation, result.model)
    assert match.structure_ok
    assert max(match.axis_errors_deg) < 2.0
    (joint,) = [j for j in result.model.joints if j.type == "prismatic"]
    f = CAMERA.K[0, 0]
    depth = seq.points_C[seq.labels == 1, 0, 2].mean()
    np.testing.assert_allclose(
        np.abs(joint.q), np.abs(seq.joints[0].q) * f / depth, atol=1.0, rtol=0.02
    )


def test_dh_parameters_of_a_two_revolute_chain():
    seq = _sequence("RR", 9, bad=0.0, lost=0.0, background=0)
    result = analyze_planar(seq.tracks)
    assert syn.match_planar_structure(seq, result.segmentation, result.model).structure_ok
    assert len(result.dh) == 2
    first, second = result.dh
    # Parallel revolute axes: no twist, no offset; a = distance between the pivots.
    joints = result.model.joints
    p1, p2 = joints[first.joint].point, joints[second.joint].point
    assert first.alpha == pytest.approx(0.0, abs=1e-9)
    assert first.d == pytest.approx(0.0, abs=1e-9)
    assert abs(first.a) == pytest.approx(np.linalg.norm(p2 - p1), rel=1e-9)


def test_no_motion_is_one_body_and_too_little_evidence_is_not_ok():
    rng = np.random.default_rng(0)
    scene = syn.scissors_scene(rng, moving_base=False)
    motion = syn.SyntheticMotion(t=np.arange(10) / 30.0)
    seq = syn.generate(scene, motion, CAMERA, rng)
    result = analyze_planar(seq.tracks)
    assert result.segmentation.num_bodies == 1
    assert result.segmentation.no_relative_motion
    assert not [j for j in result.model.joints if j.type != "disconnected"]
    one_frame = FeatureTracks(
        ids=[0, 1], uv=np.zeros((2, 1, 2)), valid=np.ones((2, 1), bool),
        colors=np.zeros((2, 3)), t=[0.0], K=np.eye(3), image_size=(10, 10),
    )  # fmt: skip
    bad = analyze_planar(one_frame)
    assert not bad.model.ok and "2 frames" in bad.model.message
    with pytest.raises(ValueError, match="tracks"):
        analyze_planar("not tracks")
    with pytest.raises(ValueError, match="distance_threshold_px"):
        PlanarConfig(distance_threshold_px=0.0)


def test_link_angle_and_target_displacement_reach_ninety_degrees():
    t = np.linspace(0, 100, 20)
    a = np.column_stack([t, np.zeros_like(t)])  # along u
    ang = 0.3
    b = np.column_stack([t * np.cos(ang), t * np.sin(ang)])
    assert link_angle(a, b) == pytest.approx(0.3, abs=1e-9)
    delta = target_joint_displacement(a, b, target_angle=np.pi / 2)
    assert delta == pytest.approx(np.pi / 2 - 0.3, abs=1e-9)
    R = np.array([[np.cos(delta), -np.sin(delta)], [np.sin(delta), np.cos(delta)]])
    assert link_angle(a, b @ R.T) == pytest.approx(np.pi / 2, abs=1e-9)
    with pytest.raises(ValueError, match="target_angle"):
        target_joint_displacement(a, b, target_angle=2.0)


def _render_scissors(num_frames=30, size=(320, 240)):
    """Images of two textured bars turning about a pivot, and the pivot's image track."""
    w, h = size
    rng = np.random.default_rng(0)
    pivot = np.array([160.0, 120.0])
    layers = []
    for ang0 in (0.0, 0.6):
        tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 1.5)
        tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        mask = np.zeros((h, w), np.uint8)
        c, s = np.cos(ang0), np.sin(ang0)
        corners = np.array([[-30, -9], [110, -9], [110, 9], [-30, 9]], float)
        poly = corners @ np.array([[c, s], [-s, c]]) + pivot
        cv2.fillConvexPoly(mask, np.rint(poly).astype(np.int32), 1)
        layers.append((tex, mask))
    frames, pivots = [], []
    for t in range(num_frames):
        s = t / (num_frames - 1)
        base = cv2.getRotationMatrix2D(tuple(pivot), -10.0 * s, 1.0)  # The pair turns 10 deg
        base[:, 2] += [12.0 * s, 6.0 * s]  # and slides.
        rel = cv2.getRotationMatrix2D(tuple(pivot), -35.0 * s, 1.0)  # Link 1 opens 35 deg.
        image = np.full((h, w), 128, np.uint8)
        for k, (tex, mask) in enumerate(layers):
            M = base if k == 0 else np.vstack([base, [0, 0, 1]])[:2] @ np.vstack([rel, [0, 0, 1]])
            warped = cv2.warpAffine(tex, M, (w, h))
            m = cv2.warpAffine(mask, M, (w, h), flags=cv2.INTER_NEAREST).astype(bool)
            image[m] = warped[m]
        frames.append(np.dstack([image] * 3))
        pivots.append(base[:, :2] @ pivot + base[:, 2])
    return frames, np.array(pivots)


def test_lk_tracks_of_rendered_scissors_give_a_revolute_joint():
    frames, pivots = _render_scissors()
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    tracker = FeatureTrackerCore(K)
    tracker.start(frames[0])
    for t, image in enumerate(frames[1:], start=1):
        tracker.step(image, t / 30.0)
    result = analyze_planar(tracker.tracks())
    model = result.model
    assert len(model.bodies) == 2
    (joint,) = [j for j in model.joints if j.type != "disconnected"]
    assert joint.type == "revolute"
    assert np.linalg.norm(joint.point[:2] - pivots[0]) < 4.0
    assert np.ptp(joint.q) == pytest.approx(np.radians(35.0), abs=np.radians(3.0))
