"""Tests of the six segmentation predictors on hand-made pairs and synthetic scenes."""

import numpy as np
import pytest

from perception import synthetic
from perception.evidence import FeatureTracks
from perception.predictors import (
    color_segmentation,
    common_frames,
    distance_3d,
    fundamental_matrix,
    long_distance,
    relative_motion,
    rigid_motion_3d,
    short_distance,
    triangulation,
)

K = np.array([[580.0, 0.0, 320.0], [0.0, 580.0, 240.0], [0.0, 0.0, 1.0]])


def _tracks(uv, valid=None, image=None, size=(640, 480)):
    uv = np.asarray(uv, dtype=float)
    n, t = uv.shape[:2]
    valid = np.ones((n, t), dtype=bool) if valid is None else np.asarray(valid)
    return FeatureTracks(
        ids=np.arange(n),
        uv=np.where(valid[..., None], uv, np.nan),
        valid=valid,
        colors=np.zeros((n, 3), dtype=np.uint8),
        t=np.arange(t) / 30.0,
        K=K,
        image_size=size,
        first_image=image,
    )


def _check_matrix(P, n):
    assert P.shape == (n, n)
    assert np.array_equal(P, P.T)
    assert np.all(np.diag(P) == 1.0)
    assert np.all(np.isfinite(P)) and P.min() >= 0.0 and P.max() <= 1.0


def test_relative_motion_rule():
    # Feature 0 at rest; 1 keeps its distance to 0 within 5 px (it wobbles by
    # exactly 5); 2 moves away by 6 px; 3 is only valid in frames 0-1, 4 only
    # in frames 2-3 (no common frame with 3).
    uv = np.zeros((5, 4, 2))
    uv[0] = [100, 100]
    uv[1] = [[150, 100], [155, 100], [150, 100], [152, 100]]
    uv[2] = [[100, 200], [100, 203], [100, 206], [100, 206]]
    uv[3] = [300, 300]
    uv[4] = [[0, 0], [0, 0], [400, 400], [450, 400]]
    valid = np.ones((5, 4), dtype=bool)
    valid[3, 2:] = False
    valid[4, :2] = False
    P = relative_motion(_tracks(uv, valid))
    _check_matrix(P, 5)
    assert P[0, 1] == 1.0  # spread 5 px: <= eps_RM
    assert P[0, 2] == 0.5  # spread 6 px
    assert P[1, 2] == 0.5
    assert P[3, 4] == 0.5  # no common frame: neutral
    # Over the common frames 2-3 only, 0 and 4 drift apart by 50 px.
    assert P[0, 4] == 0.5
    # Features 0 and 3 share frames 0-1 and never move: 1.
    assert P[0, 3] == 1.0
    assert relative_motion(_tracks(uv, valid), threshold_px=6.0)[0, 2] == 1.0


def test_common_frames():
    valid = np.array([[1, 1, 1, 0], [0, 1, 1, 1], [0, 0, 0, 1]], dtype=bool)
    first, last = common_frames(valid)
    assert first[0, 1] == 1 and last[0, 1] == 2
    assert first[0, 2] == -1 and last[0, 2] == -1
    assert first[1, 2] == 3 and last[1, 2] == 3


def test_short_distance_rule():
    uv = np.zeros((4, 3, 2))
    uv[0] = [100, 100]
    uv[1] = [[108, 100], [150, 100], [150, 100]]  # 8 px in the first frame only
    uv[2] = [[100, 150], [100, 150], [100, 109]]  # 9 px in the last frame only
    uv[3] = [[111, 100], [100, 111], [89, 100]]  # 11 px everywhere
    P = short_distance(_tracks(uv))
    _check_matrix(P, 4)
    assert P[0, 1] == 1.0
    assert P[0, 2] == 1.0
    assert P[0, 3] == 0.5
    assert P[1, 2] == 0.5


@pytest.mark.parametrize(
    ("d", "expected"),
    [(10.0, 0.5), (30.0, 0.5), (95.0, 0.5 - 65.0 / 260.0), (159.0, 0.5 - 129.0 / 260.0)]
    + [(160.0, 0.0), (300.0, 0.0)],
)
def test_long_distance_rule(d, expected):
    uv = np.zeros((2, 2, 2))
    uv[0] = [50, 50]
    uv[1] = [[50 + d, 50], [0, 0]]  # the first frame decides
    P = long_distance(_tracks(uv, size=(700, 480)))
    _check_matrix(P, 2)
    assert P[0, 1] == pytest.approx(expected)


def test_long_distance_refuses_bad_thresholds():
    with pytest.raises(ValueError, match="far_px"):
        long_distance(_tracks(np.zeros((2, 2, 2))), near_px=50.0, far_px=40.0)


def _striped_image():
    """Eight vertical stripes of 40 px in clearly different colors, 320 x 60 px."""
    image = np.full((60, 320, 3), 255, dtype=np.uint8)
    palette = np.array(
        [[200, 30, 30], [30, 200, 30], [30, 30, 200], [200, 200, 30]]
        + [[30, 200, 200], [200, 30, 200], [90, 90, 90], [0, 0, 0]],
        dtype=np.uint8,
    )
    for k in range(8):
        image[:, 40 * k : 40 * (k + 1)] = palette[k]
    return image


def test_color_segmentation_rule():
    # Feature k sits in the middle of stripe k; the segment from feature 0 to
    # feature k crosses k region boundaries.
    uv = np.zeros((6, 2, 2))
    for k in range(6):
        uv[k] = [20 + 40 * k, 30]
    tracks = _tracks(uv, image=_striped_image(), size=(320, 60))
    # sigma = 0: no smoothing, so a sharp color edge is one boundary (with the
    # thesis's sigma = 0.8 the blurred 1-2 px band at an edge is a region of
    # its own and each edge counts twice).
    P = color_segmentation(tracks, sigma=0.0)
    _check_matrix(P, 6)
    assert P[0, 1] == 1.0  # n = 1
    assert P[0, 2] == 1.0  # n = 2 = eps_min
    assert P[0, 3] == pytest.approx(0.75)  # n = 3: 1 - (3 - 2) / 4
    assert P[0, 4] == 0.5  # n = 4 = eps_max
    assert P[0, 5] == 0.5
    assert P[2, 5] == pytest.approx(0.75)
    # Thesis parameters: neighbours in one stripe stay 1, far stripes 1/2.
    Pd = color_segmentation(tracks)
    _check_matrix(Pd, 6)
    assert Pd[0, 1] <= 1.0 and Pd[0, 5] == 0.5
    uv_same = uv.copy()
    uv_same[1] = [30, 50]  # in stripe 0 with feature 0
    same_tracks = _tracks(uv_same, image=_striped_image(), size=(320, 60))
    assert color_segmentation(same_tracks)[0, 1] == 1.0
    # No image: neutral everywhere off the diagonal.
    P0 = color_segmentation(_tracks(uv, size=(320, 60)))
    assert np.all(P0[~np.eye(6, dtype=bool)] == 0.5)


def test_color_segmentation_refuses_wrong_image_size():
    with pytest.raises(ValueError, match="image"):
        color_segmentation(_tracks(np.zeros((3, 2, 2))), np.zeros((100, 100, 3), np.uint8))


def _grid(num=5, spacing=40.0, origin=(100.0, 100.0)):
    g = np.stack(np.meshgrid(np.arange(num), np.arange(num), indexing="xy"), -1).reshape(-1, 2)
    # A small deterministic jitter avoids co-circular (ambiguous) Delaunay quads.
    jitter = np.sin(np.arange(g.shape[0])[:, None] * np.array([1.3, 2.7])) * 3.0
    return np.asarray(origin) + spacing * g + jitter


def test_triangulation_marks_pairs_of_flipped_triangles():
    p0 = _grid()
    n = p0.shape[0]
    centre = 12  # the middle point of the 5x5 grid
    uv = np.repeat(p0[:, None, :], 3, axis=1)
    # Frame 1: the whole set translates (no violation). Frame 2: the centre
    # point jumps across its neighbours, beyond the next grid point.
    uv[:, 1] += [7.0, -3.0]
    uv[centre, 2] = p0[centre] + [85.0, 0.0]
    P = triangulation(_tracks(uv))
    _check_matrix(P, n)
    zero = np.argwhere(P == 0.0)
    assert zero.size > 0
    # Every violating pair involves the centre or its first-frame neighbours.
    near = np.linalg.norm(p0 - p0[centre], axis=1) < 2.5 * 40.0
    assert np.all(near[zero[:, 0]] & near[zero[:, 1]])
    assert np.any(P[centre] == 0.0)
    # Far corners keep 1 with each other.
    assert P[0, 24] == 1.0 and P[0, 4] == 1.0
    # A rigid translation alone violates nothing.
    assert np.all(triangulation(_tracks(uv[:, :2])) == 1.0)


def test_triangulation_ignores_noise_on_slivers():
    rng = np.random.default_rng(0)
    p0 = _grid()
    uv = p0[:, None, :] + rng.normal(0.0, 0.3, size=(p0.shape[0], 10, 2))
    assert np.all(triangulation(_tracks(uv)) == 1.0)


def visible_box_points(size, centre, num, rng, p_WC=(0.6, -0.8, 0.75)):
    """Points on the faces of a box that face the camera (the generator has no occlusion).

    A real tracker sees only the camera-facing faces; features on hidden faces
    would cross the visible ones in the image as the box turns.
    """
    pts = synthetic.box_points(size, 6 * num, rng)
    half = np.asarray(size) / 2.0
    on_face = np.isclose(np.abs(pts), half)
    normal = np.where(on_face, np.sign(pts), 0.0)
    view = np.asarray(p_WC) - (pts + centre)
    facing = (normal * view).sum(axis=1) > 0.0
    return (pts[facing] + centre)[:num]


def _two_free_bodies(rng, num=120):
    """Two boxes moving independently in 3-D in front of the default camera."""
    a = synthetic.SyntheticBody(
        name="a",
        points_W=visible_box_points((0.15, 0.1, 0.1), [0.5, 0.0, 0.05], num, rng),
        color=(200, 40, 40),
    )
    b = synthetic.SyntheticBody(
        name="b",
        points_W=visible_box_points((0.12, 0.12, 0.08), [0.72, 0.05, 0.04], num, rng),
        color=(40, 40, 200),
    )
    joints = (
        synthetic.SyntheticJoint(name="fa", type="free", parent=-1, child=0),
        synthetic.SyntheticJoint(name="fb", type="free", parent=-1, child=1),
    )
    return synthetic.SyntheticScene(bodies=(a, b), joints=joints)


def test_fundamental_matrix_groups_rigid_motions():
    rng = np.random.default_rng(3)
    scene = _two_free_bodies(rng)
    motion = synthetic.random_motion(scene, rng, num_frames=30)
    seq = synthetic.generate(scene, motion, synthetic.default_camera(), rng, noise_px=0.5)
    P = fundamental_matrix(seq.tracks, rng=np.random.default_rng(0))
    _check_matrix(P, seq.tracks.num_features)
    assert set(np.unique(P)) <= {0.5, 1.0}
    same = seq.labels[:, None] == seq.labels[None, :]
    off = ~np.eye(len(seq.labels), dtype=bool)
    # Most same-body pairs agree with one motion model; cross-body pairs do not.
    assert P[same & off].mean() > 0.9
    assert P[~same].mean() < 0.55
    # Without the least-squares refit only same-cluster pairs count: a subset.
    P_plain = fundamental_matrix(seq.tracks, refit=False, rng=np.random.default_rng(0))
    assert np.all(P_plain <= P)
    assert P_plain[~same].mean() < 0.55
    with pytest.raises(ValueError, match="frame_pairs"):
        fundamental_matrix(seq.tracks, frame_pairs=((0, 99),))


def test_predictors_tell_bodies_apart_on_a_synthetic_scene():
    rng = np.random.default_rng(4)
    scene = _two_free_bodies(rng)
    motion = synthetic.random_motion(scene, rng, num_frames=40)
    seq = synthetic.generate(scene, motion, synthetic.default_camera(), rng, noise_px=0.5)
    same = seq.labels[:, None] == seq.labels[None, :]
    for predictor in (relative_motion, long_distance):
        P = predictor(seq.tracks)
        _check_matrix(P, seq.tracks.num_features)
        assert P[same].mean() >= P[~same].mean(), predictor.__name__


def _tracks_xyz(xyz, valid=None):
    xyz = np.asarray(xyz, dtype=float)
    n, t = xyz.shape[:2]
    valid = np.ones((n, t), dtype=bool) if valid is None else np.asarray(valid)
    uv = 320.0 + 580.0 * xyz[..., :2] / xyz[..., 2:3]
    tracks = _tracks(uv, valid)
    import dataclasses

    return dataclasses.replace(tracks, xyz=np.where(valid[..., None], xyz, np.nan))


def test_distance_3d_rule():
    # Feature 0 at rest; 1 keeps its 3-D distance to 0 (it circles around 0);
    # 2 moves away by 2 cm (half way between 1 and 3 cm: 1/2); 3 by 5 cm (0).
    t = np.linspace(0.0, 1.0, 12)
    xyz = np.zeros((4, t.size, 3))
    xyz[:, :, 2] = 1.0
    xyz[1, :, 0] = 0.2 * np.cos(t)
    xyz[1, :, 1] = 0.2 * np.sin(t)
    xyz[2, :, 0] = -0.2 - 0.02 * t
    xyz[3, :, 1] = 0.3 + 0.05 * t
    P = distance_3d(_tracks_xyz(xyz), quantile=0.0)
    _check_matrix(P, 4)
    assert P[0, 1] == pytest.approx(1.0)
    assert P[0, 2] == pytest.approx(0.5, abs=1e-6)
    assert P[0, 3] == 0.0
    # No depth: no decision.
    P = distance_3d(_tracks(xyz[..., :2] * 100 + 300))
    assert np.all(P[~np.eye(4, dtype=bool)] == 0.5)
    with pytest.raises(ValueError, match="far_m"):
        distance_3d(_tracks_xyz(xyz), threshold_m=0.05, far_m=0.02)
    with pytest.raises(ValueError, match="quantile"):
        distance_3d(_tracks_xyz(xyz), quantile=0.5)


def test_distance_3d_ignores_a_few_frames_of_bad_depth():
    xyz = np.zeros((2, 40, 3))
    xyz[:, :, 2] = 1.0
    xyz[1, :, 0] = 0.1
    xyz[1, 7, 2] = 1.5  # one frame of depth from the background behind an edge
    assert distance_3d(_tracks_xyz(xyz))[0, 1] == 1.0
    assert distance_3d(_tracks_xyz(xyz), quantile=0.0)[0, 1] == 0.0


def test_rigid_motion_3d_separates_rigid_motions():
    rng = np.random.default_rng(3)
    scene = _two_free_bodies(rng)
    motion = synthetic.random_motion(scene, rng, num_frames=30)
    seq = synthetic.generate(
        scene, motion, synthetic.default_camera(), rng, noise_px=0.5, depth_noise_m=0.001
    )
    P = rigid_motion_3d(seq.tracks, hypotheses=500, rng=np.random.default_rng(0))
    _check_matrix(P, seq.tracks.num_features)
    same = seq.labels[:, None] == seq.labels[None, :]
    off = ~np.eye(len(seq.labels), dtype=bool)
    assert P[same & off].mean() > 0.8
    assert P[~same].mean() < 0.05
    # The same seed gives the same beliefs.
    again = rigid_motion_3d(seq.tracks, hypotheses=500, rng=np.random.default_rng(0))
    assert np.array_equal(P, again)


def test_rigid_motion_3d_refit_extends_hypotheses_to_the_whole_body():
    # One long rigid plate turning: the motion of 4 close points extrapolates
    # poorly (with noise) to the far end; the refit on all inliers does not.
    rng = np.random.default_rng(1)
    n, t = 200, 12
    p = np.c_[rng.uniform(-0.4, 0.4, n), rng.uniform(-0.1, 0.1, n), np.zeros(n)]
    xyz = np.zeros((n, t, 3))
    for k, a in enumerate(np.linspace(0.0, 0.4, t)):
        c, s_ = np.cos(a), np.sin(a)
        R = np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])
        xyz[:, k] = p @ R.T + [0.0, 0.0, 1.0]
    xyz += rng.normal(0.0, 0.001, xyz.shape)
    tracks = _tracks_xyz(xyz)
    plain = rigid_motion_3d(tracks, refits=0, hypotheses=300, rng=np.random.default_rng(0))
    refit = rigid_motion_3d(tracks, refits=1, hypotheses=300, rng=np.random.default_rng(0))
    assert plain.mean() < 0.5
    assert refit.mean() > 0.85


def test_rigid_motion_3d_without_depth_or_motion():
    xyz = np.zeros((10, 5, 3))
    xyz[..., 2] = 1.0
    xyz[:, :, 0] = np.linspace(-0.2, 0.2, 10)[:, None]
    xyz[:, :, 1] = np.linspace(0.1, -0.1, 10)[:, None] ** 2
    # Nothing moves: every point fits every (identity) hypothesis.
    assert np.all(rigid_motion_3d(_tracks_xyz(xyz)) == 1.0)
    P = rigid_motion_3d(_tracks(xyz[..., :2] * 100 + 300))
    assert np.all(P[~np.eye(10, dtype=bool)] == 0.5)
    for kwargs, name in (
        ({"threshold_m": 0.0}, "threshold_m"),
        ({"sample_size": 2}, "sample_size"),
        ({"neighbours": 1}, "neighbours"),
        ({"hypotheses": 0}, "hypotheses"),
        ({"refits": -1}, "refits"),
    ):
        with pytest.raises(ValueError, match=name):
            rigid_motion_3d(_tracks_xyz(xyz), **kwargs)
