"""Tests of the full interactive-perception system (diagrams.interactive_perception)."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from diagrams.interactive_perception import (
    ExploreConfig,
    InteractivePerception,
    StageTimes,
    build_analysis_diagram,
    build_interactive_perception,
    dense_links,
    match_bodies,
    model_signature,
    object_blobs,
    relabel_motions,
    voxel_thin,
)
from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
from perception import synthetic
from perception.evidence import BodyMotion, BodyMotions, FeatureTracks, PushCommand
from perception.tracking import TrackerConfig


def _cloud(center, n=50, size=0.05, seed=0):
    rng = np.random.default_rng(seed)
    return np.asarray(center, float) + (rng.random((n, 3)) - 0.5) * size


def test_match_bodies_keeps_ids_of_overlapping_bodies_and_gives_new_ones():
    previous = {0: _cloud((0.6, 0, 0)), 4: _cloud((0.8, 0.2, 0))}
    new = {
        0: _cloud((0.8, 0.2, 0), seed=1),  # the old body 4
        1: _cloud((0.6, 0, 0), seed=2),  # the old body 0
        2: _cloud((0.3, -0.3, 0), seed=3),  # never seen
    }
    mapping = match_bodies(previous, new, radius=0.02, next_id=2)
    assert mapping[0] == 4 and mapping[1] == 0
    assert mapping[2] == 5  # past every earlier id and next_id
    assert len(set(mapping.values())) == 3
    # One-to-one: two new bodies on one old body do not both take its id.
    two = match_bodies(
        {0: _cloud((0.6, 0, 0))},
        {0: _cloud((0.6, 0, 0), seed=5), 1: _cloud((0.6, 0, 0), seed=6)},
        radius=0.02,
    )
    assert sorted(two.values()) == [0, 1]
    assert match_bodies({}, {3: _cloud((0, 0, 0))}) == {3: 0}
    with pytest.raises(ValueError, match="radius"):
        match_bodies({}, {}, radius=0.0)
    with pytest.raises(ValueError, match="min_fraction"):
        match_bodies({}, {}, min_fraction=2.0)


def test_object_blobs_splits_separate_objects_largest_first():
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.arange(0, 0.2, 0.004), np.arange(0, 0.1, 0.004)), -1)
    big = np.c_[grid.reshape(-1, 2) + [0.5, 0.0], np.full(grid.size // 2, 0.02)]
    small = big[: len(big) // 3] + [0.0, 0.3, 0.0]  # 20 cm away: another object
    specks = rng.random((5, 3)) + [2.0, 2.0, 0.0]  # a few isolated points
    pieces = object_blobs(np.vstack([small, specks, big]), radius=0.01, min_points=10)
    assert [len(b) for b in pieces] == [len(big), len(small)]
    np.testing.assert_allclose(np.sort(pieces[0], axis=0), np.sort(big, axis=0))
    # Bridged by a row of points 8 mm apart, the two are one object.
    bridge = np.c_[np.full(40, 0.6), np.arange(0.1, 0.3, 0.005), np.full(40, 0.02)]
    (one,) = object_blobs(np.vstack([big, small, bridge]), radius=0.01, min_points=10)
    assert len(one) == len(big) + len(small) + len(bridge)
    assert object_blobs(np.zeros((0, 3))) == []
    assert object_blobs(np.full((50, 3), np.nan)) == []
    with pytest.raises(ValueError, match="points_W"):
        object_blobs(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="radius"):
        object_blobs(big, radius=-1.0)
    with pytest.raises(ValueError, match="min_points"):
        object_blobs(big, min_points=0)


def test_dense_links_give_each_depth_point_the_body_of_its_nearest_feature():
    grid = np.stack(np.meshgrid(np.arange(0, 0.2, 0.004), np.arange(0, 0.1, 0.004)), -1)
    dense = np.c_[grid.reshape(-1, 2) + [0.5, 0.0], np.full(grid.size // 2, 0.02)]
    far = np.array([[0.5, 0.6, 0.02]] * 40)  # no feature near: left out
    rng = np.random.default_rng(1)
    feats = dense[rng.choice(len(dense), 40, replace=False)] + [0.0, 0.0, 0.003]
    labels = np.where(feats[:, 0] < 0.6, 3, 7)  # body 3 left of x = 0.6, body 7 right
    labels[:2] = -1  # discarded features are ignored
    feats[2] = np.nan  # so are features without a position
    links = dense_links(np.vstack([dense, far]), feats, labels, radius=0.1, min_points=5)
    assert sorted(links) == [3, 7]
    assert sum(len(p) for p in links.values()) == len(dense)
    # The split follows the features: a few mm of slack around x = 0.6 at most.
    assert links[3][:, 0].max() < 0.62 and links[7][:, 0].min() > 0.58
    assert np.mean(links[3][:, 0] < 0.6) > 0.9 and np.mean(links[7][:, 0] >= 0.6) > 0.9
    # A body with too few dense points is left out.
    few = dense_links(dense, feats, labels, radius=0.05, min_points=len(dense))
    assert few == {}
    assert dense_links(np.zeros((0, 3)), feats, labels) == {}
    with pytest.raises(ValueError, match="depth_points_W"):
        dense_links(np.zeros((4, 2)), feats, labels)
    with pytest.raises(ValueError, match="feature_points_W"):
        dense_links(dense, feats[:, :2], labels)
    with pytest.raises(ValueError, match="feature_labels"):
        dense_links(dense, feats, labels[:3])
    with pytest.raises(ValueError, match="radius"):
        dense_links(dense, feats, labels, radius=0.0)
    with pytest.raises(ValueError, match="min_points"):
        dense_links(dense, feats, labels, min_points=0)


def test_links_after_an_analysis_are_the_dense_pieces_nearest_each_bodys_features():
    from types import SimpleNamespace

    from perception.evidence import DiscoveredBody, DiscoveredJoint, FeatureTracks, KinematicModel

    def slab(x0, y0, nx, ny, z=0.03, step=0.004):
        g = np.stack(np.meshgrid(np.arange(nx) * step, np.arange(ny) * step), -1).reshape(-1, 2)
        return np.c_[g + [x0, y0], np.full(len(g), z)]

    base = slab(0.5, 0.0, 40, 25)  # the static body's part on the object
    jar = slab(0.5, 0.3, 10, 10)  # a static distractor 20 cm away
    lid = slab(0.75, 0.0, 20, 25, z=0.05)  # the moving body
    rng = np.random.default_rng(0)
    feats = [p[rng.choice(len(p), 25, replace=False)] for p in (base, jar, lid)]
    table = np.c_[rng.random((20, 2)) * 0.4 + [0.4, -0.2], np.zeros(20)]  # static, z = 0
    xyz = np.vstack([*feats, table])
    labels = np.array([0] * 50 + [1] * 25 + [0] * 20)
    tracks = FeatureTracks(
        ids=np.arange(len(xyz)),
        uv=np.zeros((len(xyz), 2, 2)),
        valid=np.ones((len(xyz), 2), bool),
        colors=np.zeros((len(xyz), 3), np.uint8),
        t=np.array([0.0, 0.1]),
        K=np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]]),
        image_size=(320, 240),
        xyz=np.repeat(xyz[:, None, :], 2, axis=1),
        X_WC=np.eye(4),
    )
    body = [
        DiscoveredBody(id=i, points=p, feature_ids=np.arange(len(p)))
        for i, p in ((0, base), (1, lid))
    ]
    body[0] = dataclasses.replace(body[0], static=True)
    joint = DiscoveredJoint(
        parent=0,
        child=1,
        type="revolute",
        confidences=[0, 0, 1, 0],
        axis=[0, 1, 0],
        point=[0.75, 0, 0.05],
    )
    ip = InteractivePerception.__new__(InteractivePerception)
    ip.config = ExploreConfig()
    ip.model = KinematicModel(bodies=tuple(body), joints=(joint,), root=0, frame="world")
    ip.station = SimpleNamespace(camera=SimpleNamespace(X_WC=np.eye(4), K=tracks.K))
    ip.link_points_W, ip._match_points_W, ip._analysed = {}, {}, False
    ip.depth_points_W = lambda: np.vstack([base, jar, lid])
    ip._update_links(tracks, labels)
    assert sorted(ip.link_points_W) == [0, 1]
    # Dense, on the object: the base's piece without the jar, the lid's own surface.
    np.testing.assert_allclose(np.sort(ip.link_points_W[0], axis=0), np.sort(base, axis=0))
    np.testing.assert_allclose(np.sort(ip.link_points_W[1], axis=0), np.sort(lid, axis=0))
    # Matching keeps every feature of each body, the table's too.
    assert len(ip._match_points_W[0]) == 70 and len(ip._match_points_W[1]) == 25


def test_stop_waits_until_every_link_was_tried_since_the_last_change():
    from perception.evidence import DiscoveredBody, KinematicModel

    box = _cloud((0.6, 0.0, 0.03), n=40)
    bodies = (
        DiscoveredBody(id=0, points=box, feature_ids=np.arange(40), static=True),
        DiscoveredBody(id=1, points=box + 0.1, feature_ids=np.arange(40, 80)),
    )
    ip = InteractivePerception.__new__(InteractivePerception)
    ip.config = ExploreConfig(stable_interactions=3)
    ip.model = KinematicModel(bodies=bodies, joints=(), root=0, frame="world")
    ip.link_points_W = {0: box, 1: box + 0.1, 2: box[:3]}  # link 2: too few points to push
    ip._stable, ip._tried = 3, {1}
    assert ip.untried_links == [0]  # the static body's part on the object too
    assert not ip._explored()
    ip._tried = {0, 1}
    assert ip.untried_links == [] and ip._explored()
    ip._stable = 2
    assert not ip._explored()
    ip.config = ExploreConfig(stable_interactions=3, try_every_link=False)
    ip._stable, ip._tried = 3, set()
    assert ip._explored()


def test_relabel_motions_and_signature():
    poses = np.tile(np.eye(4), (3, 1, 1))
    motions = BodyMotions(
        bodies=tuple(
            BodyMotion(
                body=b, feature_rows=np.arange(3), points=np.eye(3), poses=poses, scale_known=True
            )
            for b in (0, 1)
        ),
        t=np.arange(3.0),
        mode="rgbd",
    )
    out = relabel_motions(motions, {0: 7, 1: 2})
    assert [b.body for b in out.bodies] == [7, 2]
    assert [b.body for b in motions.bodies] == [0, 1]  # the input is untouched


def test_config_validation():
    with pytest.raises(ValueError, match="mode"):
        ExploreConfig(mode="stereo")
    with pytest.raises(ValueError, match="max_pushes"):
        ExploreConfig(max_pushes=0)
    with pytest.raises(ValueError, match="stable_interactions"):
        ExploreConfig(stable_interactions=0)
    with pytest.raises(ValueError, match="settle_s"):
        ExploreConfig(settle_s=-1.0)
    with pytest.raises(ValueError, match="blob_radius_m"):
        ExploreConfig(blob_radius_m=0.0)
    with pytest.raises(ValueError, match="min_blob_points"):
        ExploreConfig(min_blob_points=0)
    with pytest.raises(ValueError, match="max_rejected"):
        ExploreConfig(max_rejected=0)
    with pytest.raises(ValueError, match="track_from"):
        ExploreConfig(track_from="approach")
    with pytest.raises(ValueError, match="park_timeout_s"):
        ExploreConfig(park=True, park_timeout_s=0.0)


class _Rec:
    def __init__(self, index, phase):
        self.index, self.phase, self.command = index, phase, object()


def _scripted_loop(phases, **config):
    """An InteractivePerception whose interactions end in the given phases (no simulation)."""
    ip = InteractivePerception.__new__(InteractivePerception)
    ip.config = ExploreConfig(**config)
    ip.records, ip.stop_reason, ip._stable = [], "", 0
    ip.plan_next = lambda times=None: "push"
    script = iter(phases)

    def run_interaction(command, times=None):
        rec = _Rec(len(ip.records), next(script))
        ip.records.append(rec)
        return rec

    ip.run_interaction = run_interaction
    return ip


def test_refused_commands_use_no_push_and_too_many_end_the_loop():
    ip = _scripted_loop(["rejected", "done", "rejected", "done", "done", "done"], max_pushes=3)
    seen = []
    ip.run(on_interaction=lambda r: seen.append(r.index))
    assert [r.phase for r in ip.records] == ["rejected", "done", "rejected", "done", "done"]
    assert ip.pushes_made == 3 and ip.rejected_count == 2 and seen == [0, 1, 2, 3, 4]
    assert ip.stop_reason == "push budget of 3 spent"
    ip = _scripted_loop(["rejected"] * 5 + ["done"], max_pushes=3, max_rejected=4)
    ip.run()
    assert len(ip.records) == 4 and ip.pushes_made == 0
    assert ip.stop_reason == "4 commands refused by the controller"


def _door(seed):
    rng = np.random.default_rng(seed)
    scene = synthetic.door_scene(rng, features_per_body=60)
    motion = synthetic.random_motion(scene, rng, num_frames=30)
    cam = synthetic.default_camera(width=320, height=240)
    seq = synthetic.generate(scene, motion, cam, rng, noise_px=0.3, depth_noise_m=0.0005)
    return seq, cam


def test_analysis_diagram_finds_the_door_accumulates_and_plans_on_it():
    """The analysis chain and planner, from synthetic tracks (no simulation)."""
    seq, cam = _door(0)
    tracks = dataclasses.replace(seq.tracks, X_WC=cam.X_WC)
    analysis = build_analysis_diagram(config=ExploreConfig(seed=3))
    times = StageTimes()
    seg, motions = analysis.analyze(tracks, times)
    assert seg.ok and seg.num_bodies >= 2
    model, sdf, message = analysis.accumulate(motions, times)
    assert times.segmentation > 0 and times.shape_motion > 0 and times.kinematics > 0
    assert 0 < times.analysis_cpu and times.as_dict()["analysis"] == times.analysis
    assert model.ok and model.frame == "world", model.message
    revolute = [j for j in model.joints if j.type == "revolute"]
    assert len(revolute) == 1
    assert np.degrees(np.arccos(min(1.0, abs(revolute[0].axis @ [0, 0, 1])))) < 5.0
    assert "<sdf" in sdf and message == ""
    assert (
        analysis.kinematics.num_interactions(
            analysis.kinematics.GetMyContextFromRoot(analysis.context)
        )
        == 1
    )
    # A second interaction (later timestamps) is accumulated, not re-counted.
    later = dataclasses.replace(motions, t=motions.t + 10.0)
    model2, _, _ = analysis.accumulate(later)
    assert (
        analysis.kinematics.num_interactions(
            analysis.kinematics.GetMyContextFromRoot(analysis.context)
        )
        == 2
    )
    assert model_signature(model2) == model_signature(model)
    # The planner pushes the links found: the moving door and the static frame (what
    # no push has moved yet is in it).
    door = revolute[0].child
    links = {b.id: b.points for b in model.bodies}
    commands = [analysis.plan(links, k) for k in range(8)]
    assert all(isinstance(c, PushCommand) and c.link in links for c in commands)
    assert door in {c.link for c in commands}
    assert analysis.plan(links, 2).action == commands[2].action  # seeded


def _small_scenario(width=160, height=120):
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "diagrams/models/objects/hinged_lid.sdf"
    return Scenario(
        objects=[ObjectPlacement(name=str(path), pose=[0.6, 0.0, 0.0, 0.0, 0.0, 0.0])],
        camera=CameraConfig(width=width, height=height, fps=10.0),
    )


def test_world_diagram_sees_the_object_before_any_push():
    ip = build_interactive_perception(
        _small_scenario(), config=ExploreConfig(tracker=TrackerConfig(max_features=100))
    )
    blob = ip.depth_points_W()
    assert len(blob) > 20
    assert np.all(blob[:, 2] > ip.config.min_height_m)
    assert np.linalg.norm(np.median(blob, axis=0)[:2] - [0.6, 0.0]) < 0.15
    # The arm is masked out: no blob point near the arm's base.
    assert np.all(np.linalg.norm(blob[:, :2], axis=1) > 0.2)
    # The objects seen in depth: the lid on its base is one connected piece.
    links = ip.object_links()
    assert list(links) == [0] and len(links[0]) >= 0.9 * len(blob)
    command = ip.plan_next()
    assert isinstance(command, PushCommand) and command.link == 0
    assert not ip.records  # planning runs nothing
    # Link points for aiming keep only what is above the table in the workspace.
    inside = ip._in_workspace(np.array([[0.6, 0.0, 0.05], [0.6, 0.0, -0.001], [3.0, 0, 0.1]]))
    assert inside.tolist() == [True, False, False]
    # The controller's clearance cloud: the same points, one per 1 cm voxel.
    cloud = ip.clearance_points()
    assert 0 < len(cloud) <= len(blob)
    assert len(np.unique(np.floor(cloud / 0.01).astype(int), axis=0)) == len(cloud)
    assert np.min(np.linalg.norm(blob[:, None] - cloud[None], axis=2), axis=1).max() < 0.018
    # An arm parked in front of the object later: the pixels it hides keep the depth
    # seen there before, and the arm's own (nearer) depth is never taken for an object.
    depth, arm = ip._depth_and_arm()
    hidden = np.isfinite(depth) & (depth > 0)
    hidden[:, : depth.shape[1] // 2] = False
    parked = np.where(hidden, 0.3 * depth, depth)  # the arm between the camera and it
    ip._depth_and_arm = lambda: (parked, arm | hidden)
    remembered = ip.clearance_points()
    np.testing.assert_array_equal(remembered, cloud)
    ip._seen_depth = None  # no memory: the hidden half is simply missing
    assert len(ip.clearance_points()) < len(cloud)
    del ip._depth_and_arm
    # Where the last interaction's features were last seen counts too (a feature lost in
    # the last frame keeps its earlier position; one never seen adds nothing).
    X_WC = np.asarray(ip.station.camera.X_WC)
    top_W = np.array([[0.6, 0.0, 0.35], [0.6, 0.05, 0.36], [0.6, 0.1, 0.37]])
    p_C = (top_W - X_WC[:3, 3]) @ X_WC[:3, :3]
    xyz = np.repeat(p_C[:, None], 2, axis=1)
    valid = np.array([[True, True], [True, False], [False, False]])
    xyz[~valid] = np.nan
    uv = np.where(valid[..., None], np.full((3, 2, 2), 100.0), np.nan)
    tracks = FeatureTracks(
        ids=np.arange(3),
        uv=uv,
        valid=valid,
        colors=np.zeros((3, 2, 3), np.uint8),
        t=np.array([0.0, 0.1]),
        K=ip.station.camera.K,
        image_size=(160, 120),
        xyz=xyz,
        X_WC=X_WC,
    )
    ip.records.append(SimpleNamespace(tracks=tracks))
    with_features = ip.clearance_points()
    assert np.isclose(with_features[:, 2], 0.35).sum() == 1
    assert np.isclose(with_features[:, 2], 0.36).sum() == 1
    assert not np.isclose(with_features[:, 2], 0.37).any()
    ip.records.clear()
    blind = dataclasses.replace(ip.config, clearance_voxel_m=0.0)
    ip.config = blind
    assert ip.clearance_points() is None


def test_voxel_thin():
    points = np.array([[0.001, 0.0, 0.0], [0.004, 0.002, 0.0], [0.012, 0.0, 0.0], [0.0, 0, 0.03]])
    np.testing.assert_array_equal(voxel_thin(points, 0.01), points[[0, 2, 3]])
    assert voxel_thin(np.zeros((0, 3)), 0.01).shape == (0, 3)
    with pytest.raises(ValueError, match="voxel"):
        voxel_thin(points, 0.0)
    with pytest.raises(ValueError, match="points_W"):
        voxel_thin([[np.nan, 0, 0]], 0.01)
    with pytest.raises(ValueError, match="clearance_voxel_m"):
        ExploreConfig(clearance_voxel_m=-0.01)


@pytest.mark.slow
def test_one_interaction_end_to_end_on_a_small_scene():
    """Push, track, analyse, accumulate and re-plan on a small camera (slow: ~30-60 s)."""
    ip = build_interactive_perception(
        _small_scenario(320, 240),
        config=ExploreConfig(max_pushes=1, tracker=TrackerConfig(max_features=150)),
    )
    assert ip.prior_bodies() == {}  # nothing seen to move yet: no prior for the segmenter
    records = ip.run()
    (rec,) = records
    assert rec.phase == "done", rec.status
    assert rec.tracks.num_frames > 20 and rec.tracks.num_features > 10
    before = rec.approach_tracks  # tracked from the start until the push phase's restart
    assert before is not None and before.num_frames >= 2
    assert before.t[-1] <= rec.tracks.t[0] + 1e-9
    assert rec.first_label_image.shape == (240, 320)
    assert ip.stop_reason.startswith("push budget")
    assert rec.times.simulate > 0 and rec.times.analysis > 0
    assert rec.times.planning > 0  # the loop's planning of the push counts in its times
    # The push history the planner reads: one push, and whether the scene moved.
    (outcome,) = ip.push_history
    assert outcome.command is rec.command and outcome.moved is rec.moved
    if ip.model.ok and any(not b.static for b in ip.model.bodies):
        assert rec.moved  # a body was seen moving, so the scene moved
    if ip.model.ok:
        assert ip.link_points_W  # perceived links to aim the next push at
        assert set(ip.link_points_W) >= {int(b) for b in np.unique(rec.labels[rec.labels >= 0])}
        assert isinstance(ip.plan_next(), PushCommand)
    if ip.model.ok and any(not b.static for b in ip.model.bodies):
        # The next push's segmentation knows the bodies found, where they were last seen.
        prior = ip.prior_bodies()
        assert set(prior) >= {int(b) for b in np.unique(rec.labels[rec.labels >= 0])}
        assert all(p.ndim == 2 and p.shape[1] == 3 for p in prior.values())


def test_a_body_hidden_while_the_body_it_rests_on_slid_is_matched_where_it_was_carried():
    """A flap on a box: the push that slides the box sees none of the flap's features, so
    its last known points are stale; the next push must still recognise it."""
    from diagrams.interactive_perception import carried_points

    rng = np.random.default_rng(0)
    box = rng.uniform([0.45, -0.05, 0.0], [0.65, 0.1, 0.12], (120, 3))
    flap = rng.uniform([0.45, 0.1, 0.12], [0.65, 0.12, 0.3], (80, 3))  # on the box's back
    cube = rng.uniform([0.75, 0.0, 0.0], [0.8, 0.05, 0.05], (40, 3))  # apart, static
    slide = np.array([0.0, -0.06, 0.0])
    table = rng.uniform([0.3, -0.3, 0.0], [0.9, 0.3, 0.0], (100, 3))
    start = np.vstack([box, table])
    end = np.vstack([box + slide, table])
    labels = np.array([7] * len(box) + [0] * len(table))
    out = carried_points({3: flap, 5: cube}, start, end, labels)
    assert set(out) == {3}  # the cube touches no body that moved
    # The flap's next sighting, where the box carried it: matched to its old id.
    seen_now = flap + slide + rng.normal(0, 0.002, flap.shape)
    assert match_bodies({3: out[3], 5: cube}, {0: seen_now}, next_id=9) == {0: 3}
    # Without the carried copy it would have been a new body.
    assert match_bodies({3: flap, 5: cube}, {0: seen_now}, next_id=9) == {0: 9}
    # A push that barely moved the box carries nothing.
    assert not carried_points({3: flap}, start, np.vstack([box + 0.002, table]), labels)
    # Far from every moving body: nothing either.
    assert not carried_points({3: flap + [0.0, 0.5, 0.0]}, start, end, labels)


def test_the_push_history_holds_refused_commands_and_skips_empty_interactions():
    from types import SimpleNamespace

    from diagrams.interactive_perception import InteractivePerception

    c = PushCommand(contact_point_W=[0.6, 0.0, 0.02], direction_W=[1, 0, 0], distance=0.05)
    records = [
        SimpleNamespace(command=c, phase="done", moved=True),
        SimpleNamespace(command=c, phase="rejected", moved=None),
        SimpleNamespace(command=None, phase="idle", moved=None),
        SimpleNamespace(command=c, phase="done", moved=False),
    ]
    history = InteractivePerception.push_history.fget(SimpleNamespace(records=records))
    assert [(h.moved, h.refused) for h in history] == [(True, False), (False, True), (False, False)]
