"""Tests of the synthetic feature-track generator."""

import numpy as np
import pytest

from perception import synthetic as syn


def _single_point_scene(p_W, joint=None):
    body = syn.SyntheticBody(name="b", points_W=np.atleast_2d(p_W))
    joints = () if joint is None else (joint,)
    return syn.SyntheticScene(bodies=(body,), joints=joints)


def test_look_at_axes():
    X = syn.look_at(np.array([0.6, -0.8, 0.75]), np.array([0.6, 0.0, 0.05]))
    R = X[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # Image right (+x) is world +x; image down (+y) has a negative world z component.
    np.testing.assert_allclose(R[:, 0], [1, 0, 0], atol=1e-12)
    assert R[2, 1] < 0
    z = np.array([0.0, 0.8, -0.7])
    np.testing.assert_allclose(R[:, 2], z / np.linalg.norm(z))


def test_projection_matches_hand_computation():
    K = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]])
    camera = syn.SyntheticCamera(K=K, width=640, height=480, X_WC=np.eye(4))
    scene = _single_point_scene([[0.1, -0.05, 2.0], [0.0, 0.0, 1.0]])
    motion = syn.SyntheticMotion(t=np.array([0.0, 0.1]))
    seq = syn.generate(scene, motion, camera, np.random.default_rng(0), noise_px=0.0)
    # u = 500 * 0.1 / 2 + 320 = 345, v = 500 * -0.05 / 2 + 240 = 227.5.
    np.testing.assert_allclose(seq.tracks.uv[0, 0], [345.0, 227.5])
    np.testing.assert_allclose(seq.tracks.uv[1, 1], [320.0, 240.0])
    np.testing.assert_allclose(seq.tracks.xyz[0, 0], [0.1, -0.05, 2.0])
    assert seq.tracks.valid.all()


def test_revolute_motion_and_camera_pose():
    # Camera 1 m above the origin looking down; a point at x = 0.1 turns about z by 90 deg.
    camera = syn.top_down_camera(center_W=(0.0, 0.0, 0.0), height_m=1.0)
    joint = syn.SyntheticJoint(name="j", type="revolute", parent=-1, child=0, axis_W=[0, 0, 1])
    scene = _single_point_scene([0.1, 0.0, 0.0], joint)
    motion = syn.SyntheticMotion(t=np.array([0.0, 1.0]), q={"j": np.array([0.0, np.pi / 2])})
    seq = syn.generate(scene, motion, camera, np.random.default_rng(0), noise_px=0.0)
    f = camera.K[0, 0]
    cx, cy = camera.K[0, 2], camera.K[1, 2]
    # Top-down camera: image right = +x, image down = -y, depth 1 m.
    np.testing.assert_allclose(seq.tracks.uv[0, 0], [cx + 0.1 * f, cy], atol=1e-9)
    np.testing.assert_allclose(seq.tracks.uv[0, 1], [cx, cy - 0.1 * f], atol=1e-9)
    np.testing.assert_allclose(seq.points_C[0, 1], [0.0, -0.1, 1.0], atol=1e-12)
    truth = seq.joints[0]
    np.testing.assert_allclose(truth.axis_C, [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(truth.point_C, [0, 0, 1], atol=1e-12)


def test_chain_labels_counts_and_kinematics():
    rng = np.random.default_rng(3)
    scene = syn.planar_chain_scene("PRPRPRP", rng, features_per_link=40, pivot_features=3)
    assert scene.num_bodies == 8
    assert [j.type[0].upper() for j in scene.joints[:7]] == list("PRPRPRP")
    assert scene.joints[7].type == "free" and scene.joints[7].child == 0
    motion = syn.random_motion(scene, rng, num_frames=30)
    seq = syn.generate(scene, motion, syn.top_down_camera(), rng, noise_px=0.0)
    n = seq.tracks.num_features
    # 40 per link, 3 pivot features on each of the three revolute children; all visible.
    assert n == 8 * 40 + 3 * 3
    np.testing.assert_array_equal(np.bincount(seq.labels), [40, 40, 43, 40, 43, 40, 43, 40])
    # Points on one body keep their pairwise distances; the body pose reproduces them.
    for b in range(8):
        rows = np.flatnonzero(seq.labels == b)
        p0 = seq.points_C[rows, 0]
        for ti in (10, 29):
            X0 = seq.body_poses_C[b, 0]
            Xt = seq.body_poses_C[b, ti]
            pred = (p0 - X0[:3, 3]) @ X0[:3, :3] @ Xt[:3, :3].T + Xt[:3, 3]
            np.testing.assert_allclose(seq.points_C[rows, ti], pred, atol=1e-12)
    # Neighbouring links really move relative to each other.
    d = seq.points_C[seq.labels == 7][:, :, :] - seq.points_C[seq.labels == 0][:1]
    assert np.ptp(np.linalg.norm(d, axis=2), axis=1).max() > 0.01


def test_bad_and_lost_fractions():
    rng = np.random.default_rng(7)
    scene = syn.scissors_scene(rng, features_per_link=200)
    motion = syn.random_motion(scene, rng, num_frames=40)
    seq = syn.generate(
        scene, motion, syn.top_down_camera(), rng, bad_fraction=0.2, lost_fraction=0.3
    )
    n = seq.tracks.num_features
    assert (seq.labels == -1).sum() == round(0.2 * n)
    assert set(np.unique(seq.bad_kind)) <= {0, 1, 2, 3}
    assert {1, 2, 3} <= set(np.unique(seq.bad_kind))
    assert seq.lost.sum() == round(0.3 * n)
    v = seq.tracks.valid
    assert v[:, 0].all()
    assert not v[seq.lost, -1].any()
    # Once lost, never valid again.
    assert np.all(np.diff(v.astype(int), axis=1) <= 0)
    assert np.all(np.isnan(seq.tracks.uv[~v]))
    # Good features follow their body within the pixel noise; drifting ones do not.
    good = seq.bad_kind == 0
    uv_true = (
        seq.points_C[..., :2] / seq.points_C[..., 2:] * seq.camera.K[0, 0] + seq.camera.K[:2, 2]
    )
    err = np.linalg.norm(seq.tracks.uv - uv_true, axis=2)
    assert np.nanmax(err[good]) < 5 * 0.5
    drift = seq.bad_kind == 2
    assert np.nanmax(err[drift]) > 5.0


def test_features_leaving_the_image_are_lost():
    K = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]])
    camera = syn.SyntheticCamera(K=K, width=640, height=480, X_WC=np.eye(4))
    joint = syn.SyntheticJoint(name="j", type="prismatic", parent=-1, child=0, axis_W=[1, 0, 0])
    scene = _single_point_scene([[0.5, 0.0, 1.0], [5.0, 0.0, 1.0]], joint)
    q = np.array([0.0, 0.1, 0.2, 0.3, 0.0])
    motion = syn.SyntheticMotion(t=np.arange(5.0), q={"j": q})
    seq = syn.generate(scene, motion, camera, np.random.default_rng(0), noise_px=0.0)
    # The second point is outside the image in frame 0 and is dropped.
    assert seq.tracks.num_features == 1
    # u = 320 + 500 (0.5 + q): leaves the image (u > 639) at q = 0.2 and never returns.
    np.testing.assert_array_equal(seq.tracks.valid[0], [True, True, False, False, False])


def test_determinism_and_seed_dependence():
    def make(seed):
        rng = np.random.default_rng(seed)
        scene = syn.prismatic_pair_scene(rng, background_features=50)
        motion = syn.random_motion(scene, rng)
        return syn.generate(
            scene, motion, syn.default_camera(), rng, bad_fraction=0.1, lost_fraction=0.1
        )

    a, b, c = make(11), make(11), make(12)
    np.testing.assert_array_equal(a.tracks.uv, b.tracks.uv)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.tracks.uv.shape != c.tracks.uv.shape or not np.array_equal(
        a.tracks.uv, c.tracks.uv, equal_nan=True
    )


@pytest.mark.parametrize("factory", [syn.door_scene, syn.drawer_scene, syn.laptop_scene])
def test_3d_scenes_are_seen_by_the_default_camera(factory):
    rng = np.random.default_rng(0)
    scene = factory(rng)
    motion = syn.random_motion(scene, rng, num_frames=20)
    seq = syn.generate(scene, motion, syn.default_camera(), rng, depth_noise_m=0.002)
    assert seq.static.any()
    for b in range(scene.num_bodies):
        assert (seq.labels == b).sum() > 50
    moving = [j for j in seq.joints if j.type in ("revolute", "prismatic")]
    assert moving and np.ptp(moving[0].q) > 0
    # Depth noise: xyz z differs from the truth by about 2 mm.
    dz = seq.tracks.xyz[..., 2] - seq.points_C[..., 2]
    assert 0.001 < np.nanstd(dz) < 0.003


def test_validation_errors():
    rng = np.random.default_rng(0)
    scene = syn.scissors_scene(rng)
    motion = syn.random_motion(scene, rng)
    with pytest.raises(ValueError, match="bad_fraction"):
        syn.generate(scene, motion, syn.top_down_camera(), rng, bad_fraction=1.5)
    with pytest.raises(ValueError, match="spec"):
        syn.planar_chain_scene("RXR", rng)
    with pytest.raises(ValueError, match="motion.q"):
        bad = syn.SyntheticMotion(t=motion.t, q={"nope": np.zeros(motion.num_frames)})
        syn.generate(scene, bad, syn.top_down_camera(), rng)
    with pytest.raises(ValueError, match="type"):
        syn.SyntheticJoint(name="j", type="ball", parent=-1, child=0)


def test_first_image_shows_body_colours():
    rng = np.random.default_rng(5)
    scene = syn.prismatic_pair_scene(rng, yaw=0.0, moving_base=False)
    motion = syn.random_motion(scene, rng, num_frames=5)
    seq = syn.generate(scene, motion, syn.top_down_camera(), rng, with_first_image=True)
    image = seq.tracks.first_image
    assert image.shape == (480, 640, 3)
    for b, body in enumerate(scene.bodies):
        # The body's centroid pixel has the body's colour.
        uv = seq.tracks.uv[seq.labels == b, 0].mean(axis=0)
        np.testing.assert_array_equal(image[int(round(uv[1])), int(round(uv[0]))], body.color)
    assert (image[0, 0] == 0).all()
