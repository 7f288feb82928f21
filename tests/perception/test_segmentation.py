"""Tests of segment_rigid_bodies on synthetic 3-D scenes and of its input checks."""

import dataclasses

import numpy as np
import pytest

from perception import synthetic
from perception.evidence import FeatureTracks
from perception.predictors import fundamental_matrix, relative_motion
from perception.segmentation import (
    DEFAULT_PREDICTORS,
    RGBD_PREDICTORS,
    SegmentationConfig,
    adjusted_rand_index,
    drop_arm_dragged,
    edge_weights,
    merge_rigid_clusters,
    prior_labels_from_points,
    segment_rigid_bodies,
    split_rigid_pieces,
)

CAMERA_POSITION = np.array([0.6, -0.8, 0.75])


def _visible_box(size, centre, num, rng):
    """Points on the camera-facing faces of an axis-aligned box (no occlusion in the generator)."""
    pts = synthetic.box_points(size, 8 * num, rng)
    normal = np.where(np.isclose(np.abs(pts), np.asarray(size) / 2.0), np.sign(pts), 0.0)
    facing = ((CAMERA_POSITION - (pts + centre)) * normal).sum(axis=1) > 0.0
    return (pts[facing] + centre)[:num]


def _scene(rng, per_body):
    """A static table and two boxes moving freely and independently in 3-D."""
    xy = rng.uniform([0.3, -0.25], [0.9, 0.3], size=(per_body, 2))
    bodies = (
        synthetic.SyntheticBody(name="table", points_W=np.c_[xy, np.zeros(per_body)], static=True),
        synthetic.SyntheticBody(
            name="a", points_W=_visible_box((0.16, 0.12, 0.1), [0.48, 0.0, 0.05], per_body, rng)
        ),
        synthetic.SyntheticBody(
            name="b", points_W=_visible_box((0.14, 0.14, 0.12), [0.74, 0.05, 0.06], per_body, rng)
        ),
    )
    joints = (
        synthetic.SyntheticJoint(name="fa", type="free", parent=-1, child=1),
        synthetic.SyntheticJoint(name="fb", type="free", parent=-1, child=2),
    )
    return synthetic.SyntheticScene(bodies=bodies, joints=joints)


def _sequence(seed, *, per_body=70, frames=50, bad=0.1, lost=0.1, with_xyz=False):
    rng = np.random.default_rng(seed)
    scene = _scene(rng, per_body)
    # Pushes that clearly move each box (at least ~4 cm or ~0.2 rad); with
    # motions of a few pixels the bodies are not told apart (see clustering).
    motion = synthetic.random_motion(
        scene, rng, num_frames=frames, free_translation=(0.04, 0.08), free_rotation=(0.2, 0.5)
    )
    return synthetic.generate(
        scene,
        motion,
        synthetic.default_camera(),
        rng,
        noise_px=0.5,
        bad_fraction=bad,
        lost_fraction=lost,
        with_xyz=with_xyz,
        depth_noise_m=0.001 if with_xyz else 0.0,
    )


def _check_recovered(seq, seg, *, min_ari=0.85):
    good = seq.labels >= 0
    assert seg.ok, seg.message
    assert seg.num_bodies == 3, seg.message
    assert adjusted_rand_index(seq.labels[good], seg.labels[good]) >= min_ari
    assert np.mean(seg.labels[good] >= 0) > 0.9  # most good features kept
    # Each true body maps to its own cluster.
    main = [np.bincount(seg.labels[seq.labels == b] + 1).argmax() - 1 for b in range(3)]
    assert sorted(main) == [0, 1, 2]


def test_three_bodies_with_noise_bad_and_lost_features():
    seq = _sequence(3)
    seg = segment_rigid_bodies(seq.tracks, rng=np.random.default_rng(3))
    _check_recovered(seq, seg)
    assert np.array_equal(seg.feature_ids, seq.tracks.ids)
    assert seg.labels.shape == (seq.tracks.num_features,)


@pytest.mark.slow
def test_recovery_rate_over_seeds():
    # Measured reliability, not a best case: on these small scenes (70
    # features per body, 50 frames) the stopping rule at 1/2 is borderline
    # (the predictors' product gives same-body pairs only 2-4 times the weight
    # of cross-body pairs), and about half of the seeds come out as one body.
    recovered = []
    for seed in range(1, 9):
        seq = _sequence(seed)
        seg = segment_rigid_bodies(seq.tracks, rng=np.random.default_rng(seed))
        good = seq.labels >= 0
        ari = adjusted_rand_index(seq.labels[good], seg.labels[good])
        recovered.append(seg.num_bodies == 3 and ari >= 0.85)
        # Never an over-segmentation into many pieces.
        assert seg.num_bodies <= 4
    assert sum(recovered) >= 4


def test_no_relative_motion_is_one_body_not_an_error():
    rng = np.random.default_rng(0)
    n, t = 40, 10
    uv = rng.uniform(50, 400, size=(n, 1, 2)) + np.zeros((1, t, 2))
    uv += [3.0, 0.0] * np.linspace(0, 1, t)[None, :, None]  # everything shifts together
    tracks = FeatureTracks(
        ids=np.arange(n),
        uv=uv,
        valid=np.ones((n, t), bool),
        colors=np.zeros((n, 3), np.uint8),
        t=np.arange(t) / 30.0,
        K=np.eye(3) * 500 + np.diag([0, 0, -499]),
        image_size=(640, 480),
    )
    seg = segment_rigid_bodies(tracks)
    assert seg.ok and seg.no_relative_motion
    assert seg.num_bodies == 1 and np.all(seg.labels == 0)


def test_a_user_predictor_can_be_added():
    seq = _sequence(4, per_body=40, frames=30, bad=0.0, lost=0.0)
    split = seq.tracks.uv[:, 0, 0] < np.median(seq.tracks.uv[:, 0, 0])

    def left_right(tracks, *, rng=None):
        """A (silly) predictor: features on the same image half belong together."""
        same = split[:, None] == split[None, :]
        return np.where(same, 1.0, 0.0)

    seg = segment_rigid_bodies(seq.tracks, predictors=(*DEFAULT_PREDICTORS, left_right))
    # No cluster straddles the two halves.
    for b in range(seg.num_bodies):
        members = seg.members(b)
        assert np.all(split[members]) or not np.any(split[members])


def test_edge_weights_are_the_product():
    seq = _sequence(5, per_body=20, frames=20, bad=0.0, lost=0.0)
    W = edge_weights(seq.tracks, (relative_motion, fundamental_matrix))
    expected = relative_motion(seq.tracks) * fundamental_matrix(
        seq.tracks, rng=np.random.default_rng(0)
    )
    np.fill_diagonal(expected, 0.0)
    assert np.allclose(W, expected)


def _small_tracks(n=10, t=5, **kw):
    rng = np.random.default_rng(0)
    return FeatureTracks(
        ids=np.arange(n),
        uv=rng.uniform(0, 100, size=(n, t, 2)),
        valid=np.ones((n, t), bool),
        colors=np.zeros((n, 3), np.uint8),
        t=np.arange(t) / 30.0,
        K=np.diag([500.0, 500.0, 1.0]),
        image_size=(640, 480),
        **kw,
    )


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="tracks"):
        segment_rigid_bodies(np.zeros((10, 5, 2)))
    with pytest.raises(ValueError, match="2 frames"):
        segment_rigid_bodies(_small_tracks(t=1))
    with pytest.raises(ValueError, match="at least 8 features"):
        segment_rigid_bodies(_small_tracks(n=7))
    # Only two features valid in two frames or more.
    tracks = _small_tracks(n=10)
    valid = np.zeros((10, 5), bool)
    valid[:, 0] = True
    valid[:2] = True
    few = dataclasses.replace(tracks, valid=valid, uv=np.where(valid[..., None], tracks.uv, np.nan))
    with pytest.raises(ValueError, match="at least 8 features"):
        segment_rigid_bodies(few)
    with pytest.raises(ValueError, match="image"):
        segment_rigid_bodies(_small_tracks(), image=np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="predictors"):
        segment_rigid_bodies(
            _small_tracks(), predictors=(lambda tracks, rng=None: np.ones((3, 3)),)
        )
    with pytest.raises(ValueError, match="predictors"):
        segment_rigid_bodies(
            _small_tracks(), predictors=(lambda tracks, rng=None: np.full((10, 10), 2.0),)
        )
    # NaN at valid positions and mismatched shapes are refused by FeatureTracks itself.
    uv = np.zeros((10, 5, 2))
    uv[3, 2] = np.nan
    with pytest.raises(ValueError, match="uv"):
        _small_tracks_from(uv)
    with pytest.raises(ValueError, match="valid"):
        FeatureTracks(
            ids=np.arange(10),
            uv=np.zeros((10, 5, 2)),
            valid=np.ones((10, 4), bool),
            colors=np.zeros((10, 3), np.uint8),
            t=np.arange(5.0),
            K=np.eye(3),
            image_size=(640, 480),
        )
    with pytest.raises(ValueError, match="stop_fraction"):
        SegmentationConfig(stop_fraction=0.0)
    with pytest.raises(ValueError, match="rigid_merge_reassign_passes"):
        SegmentationConfig(rigid_merge_reassign_passes=-1)
    with pytest.raises(ValueError, match="rigid_merge_split_hypotheses: expected >= 0"):
        SegmentationConfig(rigid_merge_split_hypotheses=-1)


def _small_tracks_from(uv):
    n, t = uv.shape[:2]
    return FeatureTracks(
        ids=np.arange(n),
        uv=uv,
        valid=np.ones((n, t), bool),
        colors=np.zeros((n, 3), np.uint8),
        t=np.arange(t) / 30.0,
        K=np.eye(3),
        image_size=(640, 480),
    )


def test_adjusted_rand_index():
    assert adjusted_rand_index([0, 0, 1, 1], [1, 1, 0, 0]) == pytest.approx(1.0)
    # Hand computation: contingency [[2, 0, 0], [0, 1, 1]] -> index 1,
    # row pairs 2, column pairs 1, expected 2 * 1 / 6, max 1.5: ARI = 4/7.
    assert adjusted_rand_index([0, 0, 1, 1], [0, 0, 1, 2]) == pytest.approx(4 / 7)
    # Discarded features (-1) are singletons, not one cluster.
    assert adjusted_rand_index([0, 0, 1, 1], [-1, -1, 0, 0]) == pytest.approx(
        adjusted_rand_index([0, 0, 1, 1], [5, 6, 0, 0])
    )
    rng = np.random.default_rng(0)
    a = rng.integers(0, 3, 2000)
    assert abs(adjusted_rand_index(a, rng.integers(0, 3, 2000))) < 0.02
    with pytest.raises(ValueError, match="labels_pred"):
        adjusted_rand_index([0, 1], [0, 1, 2])


def _imaged_sequence(seed, *, weak):
    """The small two-box scene (70 features per body, 50 frames) with a first image."""
    rng = np.random.default_rng(seed)
    scene = _scene(rng, 70)
    if weak:  # a push of 1-2.5 cm and a few degrees
        amounts = {"free_translation": (0.01, 0.025), "free_rotation": (0.03, 0.1)}
    else:
        amounts = {"free_translation": (0.04, 0.08), "free_rotation": (0.2, 0.5)}
    motion = synthetic.random_motion(scene, rng, num_frames=50, **amounts)
    return synthetic.generate(
        scene,
        motion,
        synthetic.default_camera(),
        rng,
        noise_px=0.5,
        bad_fraction=0.1,
        lost_fraction=0.1,
        with_xyz=False,
        with_first_image=True,
    )


def _cached_predictors(seq, seed):
    """The six predictors evaluated once; each returns its matrix for any subset of ids."""
    pos = {int(i): k for k, i in enumerate(seq.tracks.ids)}
    mats = [p(seq.tracks, rng=np.random.default_rng(seed)) for p in DEFAULT_PREDICTORS]

    def make(P):
        def cached(tracks, *, rng=None):
            rows = np.array([pos[int(i)] for i in tracks.ids])
            return P[np.ix_(rows, rows)]

        return cached

    return tuple(make(P) for P in mats)


def _bad_feature_bodies(seq, seg):
    """How many clusters are made mostly of bad features."""
    return sum(int(np.mean(seq.labels[seg.labels == c] < 0) > 0.5) for c in range(seg.num_bodies))


_BEFORE = SegmentationConfig(polish_passes=3, drop_sparse_clusters=False)


def test_bad_features_do_not_form_a_body():
    # A weak push: with E's first version the bad features came out as a
    # fourth body; dropping clusters held together at most half as strongly as
    # the densest one removes it, and the true bodies stay as they were.
    seq = _imaged_sequence(4, weak=True)
    predictors = _cached_predictors(seq, 4)
    before = segment_rigid_bodies(
        seq.tracks, predictors=predictors, baseline=predictors[1:3], config=_BEFORE
    )
    after = segment_rigid_bodies(seq.tracks, predictors=predictors, baseline=predictors[1:3])
    assert before.num_bodies == 4 and _bad_feature_bodies(seq, before) == 1
    assert after.num_bodies == 3 and _bad_feature_bodies(seq, after) == 0
    _check_recovered(seq, after, min_ari=0.9)


@pytest.mark.slow
def test_no_body_of_bad_features_over_seeds():
    # Rates over 16 small scenes (8 strong, 8 weak pushes), 10% bad features.
    # Measured: E's version gave a cluster made mostly of bad features in 4 of
    # 16 runs; now in none, and never more clusters than before. (What is
    # still weak: on these small scenes about half of the runs merge two
    # bodies: the true partition's cut ratio is itself near the 1/2 rule.)
    extra_before = extra_after = 0
    for weak in (False, True):
        for seed in range(8):
            seq = _imaged_sequence(seed, weak=weak)
            predictors = _cached_predictors(seq, seed)
            kw = {"predictors": predictors, "baseline": predictors[1:3]}
            before = segment_rigid_bodies(seq.tracks, config=_BEFORE, **kw)
            after = segment_rigid_bodies(seq.tracks, **kw)
            extra_before += _bad_feature_bodies(seq, before)
            extra_after += _bad_feature_bodies(seq, after)
            assert after.num_bodies <= before.num_bodies
            good = seq.labels >= 0
            ari_before = adjusted_rand_index(seq.labels[good], before.labels[good])
            ari_after = adjusted_rand_index(seq.labels[good], after.labels[good])
            assert ari_after >= ari_before - 0.03
    assert extra_before >= 3
    assert extra_after == 0


def test_rigid_merge_joins_pieces_of_one_body_only():
    seq = _sequence(5, bad=0.0, lost=0.0, with_xyz=True)
    truth = seq.labels.copy()
    # Body 1 cut in two halves (by image column): one rigid motion fits both.
    rows = np.flatnonzero(truth == 1)
    u = seq.tracks.uv[rows, 0, 0]
    split = truth.copy()
    split[rows[u > np.median(u)]] = 3
    merged = merge_rigid_clusters(seq.tracks, split)
    assert adjusted_rand_index(truth, merged) == 1.0
    # The true bodies moved relative to each other: nothing merges.
    assert adjusted_rand_index(truth, merge_rigid_clusters(seq.tracks, truth)) == 1.0
    # Without depth the labels come back unchanged.
    no_depth = dataclasses.replace(seq.tracks, xyz=None)
    assert np.array_equal(merge_rigid_clusters(no_depth, split), split)
    with pytest.raises(ValueError, match="labels"):
        merge_rigid_clusters(seq.tracks, split[:-1])


def _drifting(tracks, rows, seed):
    """``tracks`` with the 3-D points of ``rows`` drifting independently (a random walk of
    1 cm a frame): tracks that slid off their bodies."""
    rng = np.random.default_rng(seed)
    xyz = np.array(tracks.xyz)
    xyz[rows] += np.cumsum(rng.normal(0.0, 0.01, (len(rows), xyz.shape[1], 3)), axis=1)
    return dataclasses.replace(tracks, xyz=xyz)


def test_rigid_merge_drops_a_cluster_that_moves_no_rigid_way():
    seq = _sequence(6, bad=0.0, lost=0.0, with_xyz=True)
    labels = seq.labels.copy()
    rows = np.flatnonzero(labels == 2)[:20]  # 20 features of body 2 drift
    labels[rows] = 3
    tracks = _drifting(seq.tracks, rows, 0)
    out = merge_rigid_clusters(tracks, labels)
    assert np.all(out[rows] == -1)
    keep = labels != 3
    assert adjusted_rand_index(labels[keep], out[keep]) == 1.0


def test_rigid_merge_splits_a_cluster_of_two_bodies_into_them():
    """The planar chain (benchmarks/tasks.py seed 8): the min-cut left the two moving
    links in one cluster of 40 features, which no one rigid motion carries; discarded
    whole, the model lost the first joint. It is split into its rigid pieces; what moves
    no rigid way is still discarded."""
    seq = _sequence(6, bad=0.0, lost=0.0, with_xyz=True)
    truth = seq.labels.copy()
    junk = np.flatnonzero(truth == 0)[:6]
    tracks = _drifting(seq.tracks, junk, 1)
    mixed = truth.copy()
    mixed[(truth == 1) | (truth == 2)] = 1
    mixed[junk] = 1
    out = merge_rigid_clusters(tracks, mixed)
    assert np.all(out[junk] == -1)
    keep = np.ones(truth.size, bool)
    keep[junk] = False
    assert adjusted_rand_index(truth[keep], out[keep]) == 1.0
    assert np.array_equal(out, merge_rigid_clusters(tracks, mixed))  # deterministic
    whole = merge_rigid_clusters(tracks, mixed, split_hypotheses=0)
    assert np.all(whole[mixed == 1] == -1)
    assert adjusted_rand_index(truth[mixed == 0], whole[mixed == 0]) == 1.0


def test_split_rigid_pieces_refuses_bad_parameters():
    x0 = np.zeros((10, 3))
    xk = np.zeros((2, 10, 3))
    kn = np.ones((2, 10), bool)
    with pytest.raises(ValueError, match="min_size: expected an integer >= 3"):
        split_rigid_pieces(x0, xk, kn, np.arange(10), threshold_m=0.01, min_size=2)
    with pytest.raises(ValueError, match="hypotheses: expected an integer >= 1"):
        split_rigid_pieces(x0, xk, kn, np.arange(10), threshold_m=0.01, hypotheses=0)
    assert split_rigid_pieces(x0, xk, kn, np.arange(5), threshold_m=0.01) == []


def test_rgbd_predictors_recover_three_bodies_with_bad_and_lost_features():
    seq = _sequence(7, with_xyz=True)
    seg = segment_rigid_bodies(seq.tracks, predictors=RGBD_PREDICTORS)
    _check_recovered(seq, seg, min_ari=0.9)


def test_a_body_of_features_beside_the_arm_is_dropped():
    """Features the arm's retract dragged along its edge move rigidly together: a body
    whose features (all but ``1 - arm_share``) were within ``arm_margin_px`` of the arm is
    discarded; a body with features farther off (a pushed link) is kept."""
    seq = _sequence(7, with_xyz=True)
    truth = seq.labels
    assert _body_count(seq.tracks) == 3
    near = np.full(seq.tracks.num_features, np.inf)
    near[truth == 2] = 5.0  # every feature of box b came within 5 px of the arm
    near[truth == 0] = 3.0  # a few static ones too
    tracks = dataclasses.replace(seq.tracks, arm_distance_px=near)
    # Box b has about 70 features: more than a dragged cluster (arm_max_features, 14).
    assert _body_count(tracks) == 3
    small = SegmentationConfig(arm_max_features=100)
    seg = segment_rigid_bodies(tracks, predictors=RGBD_PREDICTORS, config=small)
    assert seg.num_bodies == 2, seg.message
    assert "beside the arm" in seg.message
    assert np.mean(seg.labels[truth == 2] == -1) > 0.9
    assert np.mean(seg.labels[truth == 1] >= 0) > 0.9
    # Off (0), or a body with more than 1 - arm_share of its features farther away: kept.
    off = SegmentationConfig(arm_margin_px=0.0, arm_max_features=100)
    assert _body_count(tracks, off) == 3
    rows = np.flatnonzero(truth == 2)
    near[rows[: len(rows) // 5]] = 40.0
    assert _body_count(dataclasses.replace(seq.tracks, arm_distance_px=near), small) == 3


def _body_count(tracks, config=None):
    return segment_rigid_bodies(tracks, predictors=RGBD_PREDICTORS, config=config).num_bodies


def test_drop_arm_dragged_keeps_the_largest_body_and_renumbers():
    labels = np.array([0] * 6 + [1] * 4 + [2] * 3 + [-1])
    dist = np.array([1.0] * 6 + [2.0, 2.0, 2.0, 30.0] + [1.0] * 3 + [0.0])
    # Body 0 (largest) is beside the arm but kept; body 2 goes; body 1 has 3/4 near.
    out = drop_arm_dragged(labels, dist, margin_px=16.0, share=0.9)
    np.testing.assert_array_equal(out, [0] * 6 + [1] * 4 + [-1] * 4)
    out = drop_arm_dragged(labels, dist, margin_px=16.0, share=0.75)
    np.testing.assert_array_equal(out, [0] * 6 + [-1] * 8)
    # Only bodies of at most max_features go: body 1 (4 features) stays with 3.
    out = drop_arm_dragged(labels, dist, margin_px=16.0, share=0.75, max_features=3)
    np.testing.assert_array_equal(out, [0] * 6 + [1] * 4 + [-1] * 4)
    with pytest.raises(ValueError, match="max_features"):
        drop_arm_dragged(labels, dist, margin_px=16.0, share=0.9, max_features=0)
    with pytest.raises(ValueError, match="arm_max_features"):
        SegmentationConfig(arm_max_features=0)
    untouched = drop_arm_dragged(labels, np.full(14, np.inf), margin_px=16.0, share=0.9)
    np.testing.assert_array_equal(untouched, labels)
    with pytest.raises(ValueError, match="arm_distance_px: expected shape"):
        drop_arm_dragged(labels, dist[:3], margin_px=16.0, share=0.9)
    with pytest.raises(ValueError, match="margin_px"):
        drop_arm_dragged(labels, dist, margin_px=0.0, share=0.9)
    with pytest.raises(ValueError, match="share"):
        drop_arm_dragged(labels, dist, margin_px=16.0, share=0.0)
    with pytest.raises(ValueError, match="arm_share"):
        SegmentationConfig(arm_share=1.5)
    with pytest.raises(ValueError, match="arm_margin_px"):
        SegmentationConfig(arm_margin_px=-1.0)


def _door_sequence(seed, turn=0.5):
    """The synthetic cabinet door turning ``turn`` rad about its hinge, rgbd tracks (1 mm
    noise)."""
    rng = np.random.default_rng(seed)
    scene = synthetic.door_scene(rng, features_per_body=150)
    frames = 30
    motion = synthetic.SyntheticMotion(
        t=np.arange(frames) / 30.0, q={"hinge": np.linspace(0.0, turn, frames)}
    )
    return synthetic.generate(
        scene,
        motion,
        synthetic.default_camera(),
        rng,
        noise_px=0.5,
        depth_noise_m=0.001,
        with_xyz=True,
    )


def test_rigid_merge_moves_features_near_a_hinge_to_the_body_that_carries_them():
    seq = _door_sequence(11)
    truth = seq.labels.copy()
    # The door features within 4 cm of the hinge axis (x = 0.45 m) are given to the frame:
    # they move little, and pairwise beliefs near an axis cannot tell the two bodies apart.
    x_W = (seq.tracks.X_WC[:3, :3] @ seq.points_C[:, 0].T).T + seq.tracks.X_WC[:3, 3]
    near = np.flatnonzero((truth == 1) & (np.abs(x_W[:, 0] - 0.45) < 0.04))
    assert near.size >= 10
    wrong = truth.copy()
    wrong[near] = 0
    fixed = merge_rigid_clusters(seq.tracks, wrong)
    assert adjusted_rand_index(truth, fixed) == 1.0
    # Without the reassignment they stay with the frame.
    kept = merge_rigid_clusters(seq.tracks, wrong, reassign_passes=0)
    assert np.all(kept[near] == kept[0])  # body 0 = the frame
    assert adjusted_rand_index(truth, kept) < 0.99

    # segment_rigid_bodies passes SegmentationConfig.rigid_merge_reassign_passes on.
    def labels_given(tracks, *, rng=None):
        return (wrong[:, None] == wrong[None, :]).astype(float)

    for passes, expected in ((2, 1.0), (0, adjusted_rand_index(truth, kept))):
        seg = segment_rigid_bodies(
            seq.tracks,
            predictors=(labels_given,),
            baseline=(),
            config=SegmentationConfig(rigid_merge=True, rigid_merge_reassign_passes=passes),
        )
        assert adjusted_rand_index(truth, seg.labels) == pytest.approx(expected)


def test_rigid_merge_keeps_apart_bodies_that_moved_apart_before():
    """A door nudged 1.7 deg beside its frame: one rotation about the hinge carries both
    within the 1 cm tolerance, and they merge. Known from an earlier push to be two
    bodies (prior labels), the door's points are held to the frame's own motion (a few
    mm off it): they stay apart. Pieces of one earlier body still merge, and so do two
    pieces on two earlier bodies that move as one."""
    seq = _door_sequence(11, turn=0.03)
    truth = seq.labels.copy()
    kw = {"reassign_passes": 0}
    merged = merge_rigid_clusters(seq.tracks, truth, **kw)
    assert np.unique(merged[merged >= 0]).size == 1
    apart = merge_rigid_clusters(seq.tracks, truth, prior_labels=truth, **kw)
    assert adjusted_rand_index(truth, apart) == 1.0
    one_body = merge_rigid_clusters(seq.tracks, truth, prior_labels=np.zeros_like(truth), **kw)
    assert np.array_equal(one_body, merged)
    # The door (opened 0.5 rad) in two halves, each on its own earlier body: they move
    # as one and merge.
    wide = _door_sequence(12)
    rows = np.flatnonzero(wide.labels == 1)
    u = wide.tracks.uv[rows, 0, 0]
    halves = wide.labels.copy()
    halves[rows[u > np.median(u)]] = 2
    out = merge_rigid_clusters(wide.tracks, halves, prior_labels=halves, **kw)
    assert adjusted_rand_index(wide.labels, out) == 1.0
    # A generous tolerance lets the nudged door merge again.
    loose = merge_rigid_clusters(
        seq.tracks, truth, prior_labels=truth, prior_tolerance_m=0.05, **kw
    )
    assert np.array_equal(loose, merged)
    with pytest.raises(ValueError, match="prior_labels"):
        merge_rigid_clusters(seq.tracks, truth, prior_labels=truth[:-1])
    with pytest.raises(ValueError, match="prior_tolerance_m"):
        merge_rigid_clusters(seq.tracks, truth, prior_tolerance_m=0.0)


def test_segment_rigid_bodies_takes_the_earlier_bodies_as_world_points():
    seq = _door_sequence(11, turn=0.03)
    truth = seq.labels.copy()
    tracks = seq.tracks
    X = np.asarray(tracks.X_WC)
    p_W = tracks.xyz[:, 0] @ X[:3, :3].T + X[:3, 3]
    bodies = {7: p_W[truth == 0], 9: p_W[truth == 1]}
    prior = prior_labels_from_points(tracks, bodies, radius=0.005)
    assert np.array_equal(prior, np.where(truth == 0, 7, 9))
    far = prior_labels_from_points(tracks, {3: p_W[truth == 0] + [0.0, 0.0, 1.0]})
    assert np.all(far == -1)
    assert prior_labels_from_points(dataclasses.replace(tracks, xyz=None), bodies) is None
    with pytest.raises(ValueError, match="radius"):
        prior_labels_from_points(tracks, bodies, radius=0.0)
    with pytest.raises(ValueError, match=r"prior_bodies\[7\]"):
        prior_labels_from_points(tracks, {7: np.zeros((4, 2))})

    def labels_given(tracks, *, rng=None):
        return (truth[:, None] == truth[None, :]).astype(float)

    config = SegmentationConfig(rigid_merge=True, rigid_merge_reassign_passes=0)
    kw = {"predictors": (labels_given,), "baseline": (), "config": config}
    assert segment_rigid_bodies(tracks, **kw).num_bodies == 1
    seg = segment_rigid_bodies(tracks, prior_bodies=bodies, **kw)
    assert seg.num_bodies == 2 and adjusted_rand_index(truth, seg.labels) == 1.0
    assert segment_rigid_bodies(tracks, prior_bodies={}, **kw).num_bodies == 1
    with pytest.raises(ValueError, match="prior_radius_m"):
        SegmentationConfig(prior_radius_m=0.0)


def test_rigid_merge_reassignment_moves_nothing_when_the_labels_are_right():
    seq = _door_sequence(12)
    truth = seq.labels.copy()
    out = merge_rigid_clusters(seq.tracks, truth)
    assert adjusted_rand_index(truth, out) == 1.0
    # A discarded feature stays discarded, and a kept feature that no cluster's motion
    # carries within the threshold (it slid by 5 cm) stays where it was.
    xyz = np.array(seq.tracks.xyz)
    labels = truth.copy()
    labels[:5] = -1
    slid = int(np.flatnonzero(truth == 1)[0])
    xyz[slid, 10:] += np.array([0.05, 0.0, 0.0])
    tracks = dataclasses.replace(seq.tracks, xyz=xyz)
    out = merge_rigid_clusters(tracks, labels)
    assert np.all(out[:5] == -1)
    assert out[slid] == out[np.flatnonzero(truth == 1)[1]]
    assert adjusted_rand_index(labels[labels >= 0], out[labels >= 0]) == 1.0


def test_rigid_merge_tolerance_grows_with_the_motion():
    seq = _door_sequence(14)
    truth = seq.labels.copy()
    xyz = np.array(seq.tracks.xyz)
    # The door features that move farthest lag 10 % of their motion (LK tracks lag; edge
    # features slide): 1.3 cm and more off the door's rigid motion at the end of the turn.
    door = np.flatnonzero(truth == 1)
    moved = np.linalg.norm(xyz[door, -1] - xyz[door, 0], axis=1)
    lag = door[np.argsort(-moved)[:15]]
    assert np.linalg.norm(xyz[lag, -1] - xyz[lag, 0], axis=1).min() > 0.13
    xyz[lag] -= 0.1 * (xyz[lag] - xyz[lag, :1])
    tracks = dataclasses.replace(seq.tracks, xyz=xyz)
    split = truth.copy()
    split[lag] = 2
    # A fixed 1 cm tolerance keeps them apart as a third body; the relative one
    # merges them into the door (one feature next to the hinge may go to the frame:
    # the lagging features now bias the door's fit), and keeps the door and its frame
    # apart.
    assert np.unique(merge_rigid_clusters(tracks, split, relative=0.0)).size == 3
    merged = merge_rigid_clusters(tracks, split)
    assert np.unique(merged).size == 2
    assert np.all(merged[lag] == merged[door[0]])
    assert adjusted_rand_index(truth, merged) > 0.95
    assert adjusted_rand_index(truth, merge_rigid_clusters(seq.tracks, truth)) == 1.0


def test_segmentation_forgets_depth_after_a_jump():
    seq = _door_sequence(14)
    xyz = np.array(seq.tracks.xyz)
    # 12 frame features get covered at frame 20: their depth jumps 2 cm towards the
    # camera. Their 3-D tracks then follow neither body; without the jump rule they
    # come out as a body of their own (or are dropped).
    covered = np.flatnonzero(seq.labels == 0)[:12]
    ray = xyz[covered, 20:] / np.linalg.norm(xyz[covered, 20:], axis=-1, keepdims=True)
    xyz[covered, 20:] -= 0.02 * ray
    tracks = dataclasses.replace(seq.tracks, xyz=xyz)
    truth = seq.labels.copy()
    split = truth.copy()
    split[covered] = 2

    def labels_given(tracks, *, rng=None):
        return (split[:, None] == split[None, :]).astype(float)

    def run(depth_jump_m):
        return segment_rigid_bodies(
            tracks,
            predictors=(labels_given,),
            baseline=(),
            config=SegmentationConfig(rigid_merge=True, depth_jump_m=depth_jump_m),
        )

    assert adjusted_rand_index(truth, run(0.01).labels) == 1.0
    assert adjusted_rand_index(truth, run(0.0).labels) < 0.99
    with pytest.raises(ValueError, match="depth_jump_m"):
        SegmentationConfig(depth_jump_m=-1.0)


def test_rigid_merge_replaces_the_sparse_cluster_drop():
    seq = _door_sequence(15)
    truth = seq.labels.copy()
    door = np.flatnonzero(truth == 1)
    piece = np.full(truth.size, 0)
    piece[door[: door.size // 2]] = 1  # door piece A: dense
    piece[door[door.size // 2 :]] = 2  # door piece B: sparse, weakly tied to A
    inside = np.array([1.0, 1.0, 0.45, 0.3])

    def given(tracks, *, rng=None):
        # The segmentation passes the usable features only (valid in >= 2 frames).
        p = piece[np.searchsorted(seq.tracks.ids, tracks.ids)]
        same = p[:, None] == p[None, :]
        W = np.where(same, inside[p][:, None], 0.01)
        ab = (p == 1) | (p == 2)
        return np.where(ab[:, None] & ab[None, :] & ~same, 0.2, W)

    def run(tracks, **kw):
        return segment_rigid_bodies(
            tracks,
            predictors=(given,),
            baseline=(),
            config=SegmentationConfig(rigid_merge=True, **kw),
        )

    # With the sparse drop, piece B (at most half as dense as piece A) is lost before
    # the merge; without it, B is part of the door (which as a whole, A, B and their
    # weak ties, is less than half as dense as the frame: a density test after the
    # merge would drop the whole door).
    early, default = run(seq.tracks, sparse_drop_with_merge=True), run(seq.tracks)
    assert np.all(early.labels[piece == 2] == -1)
    assert np.all(early.labels[piece == 1] >= 0)
    assert default.num_bodies == 2
    assert adjusted_rand_index(truth, default.labels) > 0.95  # a few hinge features move
    # A weakly tied cluster is kept when it moves rigidly (20 door features that also
    # slide 5 cm sideways: a third body) and dropped when it does not (a random walk).
    xyz = np.array(seq.tracks.xyz)
    odd = door[:20]
    slide = np.linspace(0.0, 0.05, xyz.shape[1])[None, :, None] * np.array([1.0, 0.0, 0.0])
    piece[door] = 1
    piece[odd] = 3
    rigid = xyz.copy()
    rigid[odd] += slide
    third = run(dataclasses.replace(seq.tracks, xyz=rigid))
    assert third.num_bodies == 3
    assert np.all(third.labels[odd] == third.labels[odd[0]])
    walk = xyz.copy()
    rng = np.random.default_rng(1)
    walk[odd] += np.cumsum(rng.normal(0.0, 0.01, (odd.size, xyz.shape[1], 3)), axis=1)
    dropped = run(dataclasses.replace(seq.tracks, xyz=walk))
    assert dropped.num_bodies == 2
    assert np.all(dropped.labels[odd] == -1)


def test_rigid_reassignment_keeps_the_fixed_tolerance():
    seq = _door_sequence(14)
    truth = seq.labels.copy()
    xyz = np.array(seq.tracks.xyz)
    door = np.flatnonzero(truth == 1)
    moved = np.linalg.norm(xyz[door, -1] - xyz[door, 0], axis=1)
    far, follows = door[np.argsort(-moved)[:2]]
    # Both are put in the frame's cluster; 'far' lags 10 % of its motion (> 1 cm off
    # the door's rigid motion), 'follows' follows the door.
    xyz[far] -= 0.1 * (xyz[far] - xyz[far, :1])
    tracks = dataclasses.replace(seq.tracks, xyz=xyz)
    labels = truth.copy()
    labels[[far, follows]] = 0
    out = merge_rigid_clusters(tracks, labels)
    frame = out[np.flatnonzero(truth == 0)[0]]
    other_door = out[door[~np.isin(door, [far, follows])][0]]
    assert other_door != frame
    # Only a motion that carries a feature within the fixed 1 cm takes it: 'follows' goes
    # to the door, 'far' (within the merge's motion-relative tolerance only) stays.
    assert out[follows] == other_door
    assert out[far] == frame


@pytest.mark.slow
def test_a_slid_rigid_object_is_one_body():
    # Scissors slid 25 cm and turned 20 degrees on the table without opening, tracks
    # lagging 4-12 % of their motion (image and depth), a static table-top background:
    # two bodies (the end-to-end runs over-segmented such a push).
    rng = np.random.default_rng(0)
    scene = synthetic.scissors_scene(rng, background_features=150, opening=0.6)
    frames = 40
    s = np.linspace(0.0, 1.0, frames)
    c = np.array([0.6, 0.0, 0.0])
    D = np.tile(np.eye(4), (frames, 1, 1))
    for k in range(frames):
        R = synthetic.rotation_about_axis(np.array([0.0, 0.0, 1.0]), 0.35 * s[k])
        D[k, :3, :3] = R
        D[k, :3, 3] = c - R @ c + np.array([0.0, 0.25 * s[k], 0.0])
    motion = synthetic.SyntheticMotion(t=np.arange(frames) / 30.0, poses={"base": D})
    seq = synthetic.generate(
        scene,
        motion,
        synthetic.default_camera(),
        rng,
        noise_px=0.5,
        depth_noise_m=0.001,
        with_xyz=True,
    )
    tracks = seq.tracks
    lag = 0.08 * rng.uniform(0.5, 1.5, size=(tracks.num_features, 1, 1))
    xyz = np.array(tracks.xyz) - lag * (tracks.xyz - tracks.xyz[:, :1])
    uv = np.array(tracks.uv) - lag * (tracks.uv - tracks.uv[:, :1])
    tracks = dataclasses.replace(tracks, xyz=xyz, uv=uv)
    truth = np.where(seq.labels == 2, 0, 1)  # the two links moved as one
    seg = segment_rigid_bodies(tracks, predictors=RGBD_PREDICTORS, rng=np.random.default_rng(0))
    assert seg.num_bodies == 2
    assert adjusted_rand_index(truth, seg.labels) > 0.9
