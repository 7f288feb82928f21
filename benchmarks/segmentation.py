"""Benchmark of the 3-D rigid-body segmentation (thesis chapter 7) on synthetic scenes.

For each scene (feature tracks from :mod:`perception.synthetic`: 3-D rigid
motions through a pinhole camera, Gaussian noise, bad and lost features) and for
each predictor alone, all six together and the rgbd set (the six and the metric
rigid-motion predictor, on the same scene with depth), prints: clusters found vs true
bodies, the adjusted Rand index over the good features, and the share of good
features kept. Then times (wall and CPU) each predictor and the clustering on a
500-feature x 300-frame scene, with the fundamental-matrix predictor at its default
number of hypotheses and at the thesis's 500,000, and the later stages of the analysis
(shape and motion, kinematic structure) in both modes, with the whole analysis's CPU time.

Scenes put features only on the faces of each box that face the camera in the
first frame: the generator has no occlusion, and features on hidden faces would
cross the visible ones in the image, which a real tracker never sees.

Usage: ``python benchmarks/segmentation.py [--seeds 3] [--quick] [--timing-only]``. Timings
depend on the machine's load; the table says so.
"""

from __future__ import annotations

import argparse
import functools
import time

import numpy as np

from perception import synthetic
from perception.clustering import ClusteringConfig, cluster_affinity
from perception.jlinkage import JLinkageConfig
from perception.kinematics import analyze_kinematic_structure
from perception.predictors import (
    color_segmentation,
    fundamental_matrix,
    long_distance,
    relative_motion,
    rigid_motion_3d,
    short_distance,
    triangulation,
)
from perception.segmentation import (
    DEFAULT_BASELINE,
    DEFAULT_PREDICTORS,
    RGBD_PREDICTORS,
    SegmentationConfig,
    adjusted_rand_index,
    segment_rigid_bodies,
)
from perception.shape_motion import estimate_shape_and_motion

CAMERA_POSITION = np.array([0.6, -0.8, 0.75])


def visible_box_points(size, X_WB, num, rng):
    """``num`` points on the faces of a box (pose X_WB) that face the camera."""
    size = np.asarray(size, dtype=float)
    pts = synthetic.box_points(tuple(size), 8 * num, rng)
    on_face = np.isclose(np.abs(pts), size / 2.0)
    normal_B = np.where(on_face, np.sign(pts), 0.0)
    p_W = pts @ X_WB[:3, :3].T + X_WB[:3, 3]
    n_W = normal_B @ X_WB[:3, :3].T
    facing = ((CAMERA_POSITION - p_W) * n_W).sum(axis=1) > 0.0
    return p_W[facing][:num]


def _pose(p, yaw=0.0):
    X = np.eye(4)
    X[:3, :3] = synthetic.rotation_about_axis(np.array([0.0, 0.0, 1.0]), yaw)
    X[:3, 3] = p
    return X


def _background(rng, num):
    """Static table-top texture around the workspace centre."""
    xy = rng.uniform([0.3, -0.25], [0.9, 0.3], size=(num, 2))
    return synthetic.SyntheticBody(
        name="table", points_W=np.c_[xy, np.zeros(num)], static=True, color=(90, 90, 90)
    )


def two_boxes_scene(rng, per_body=150):
    """A static table and two boxes moving freely and independently in 3-D."""
    bodies = (
        _background(rng, per_body),
        synthetic.SyntheticBody(
            name="box_a",
            points_W=visible_box_points(
                (0.16, 0.12, 0.1), _pose([0.48, 0.0, 0.05], 0.3), per_body, rng
            ),
            color=(200, 40, 40),
        ),
        synthetic.SyntheticBody(
            name="box_b",
            points_W=visible_box_points(
                (0.14, 0.14, 0.12), _pose([0.74, 0.05, 0.06], -0.2), per_body, rng
            ),
            color=(40, 40, 200),
        ),
    )
    joints = (
        synthetic.SyntheticJoint(name="free_a", type="free", parent=-1, child=1),
        synthetic.SyntheticJoint(name="free_b", type="free", parent=-1, child=2),
    )
    return synthetic.SyntheticScene(bodies=bodies, joints=joints)


def door_scene(rng, per_body=150):
    """A static cabinet with a door on a vertical hinge (a revolute joint)."""
    frame = synthetic.SyntheticBody(
        name="cabinet",
        points_W=visible_box_points((0.4, 0.3, 0.44), _pose([0.6, 0.2, 0.22]), per_body, rng),
        static=True,
        color=(120, 120, 120),
    )
    door = synthetic.SyntheticBody(
        name="door",
        points_W=visible_box_points((0.3, 0.02, 0.36), _pose([0.6, 0.03, 0.22]), per_body, rng),
        color=(200, 120, 40),
    )
    hinge = synthetic.SyntheticJoint(
        name="hinge",
        type="revolute",
        parent=0,
        child=1,
        axis_W=[0, 0, 1],
        point_W=[0.45, 0.03, 0.0],
    )
    return synthetic.SyntheticScene(bodies=(frame, door), joints=(hinge,))


def drawers_scene(rng, per_body=120):
    """A static cabinet with two drawers sliding out along -y (prismatic joints)."""
    cabinet = synthetic.SyntheticBody(
        name="cabinet",
        points_W=visible_box_points((0.42, 0.3, 0.36), _pose([0.6, 0.18, 0.18]), per_body, rng),
        static=True,
        color=(120, 120, 120),
    )
    top = synthetic.SyntheticBody(
        name="top_drawer",
        points_W=visible_box_points((0.36, 0.04, 0.13), _pose([0.6, 0.01, 0.26]), per_body, rng),
        color=(40, 160, 40),
    )
    bottom = synthetic.SyntheticBody(
        name="bottom_drawer",
        points_W=visible_box_points((0.36, 0.04, 0.13), _pose([0.6, 0.01, 0.1]), per_body, rng),
        color=(160, 40, 160),
    )
    joints = (
        synthetic.SyntheticJoint(
            name="slide_top", type="prismatic", parent=0, child=1, axis_W=[0, -1, 0]
        ),
        synthetic.SyntheticJoint(
            name="slide_bottom", type="prismatic", parent=0, child=2, axis_W=[0, -1, 0]
        ),
    )
    return synthetic.SyntheticScene(bodies=(cabinet, top, bottom), joints=joints)


SCENES = {"two_boxes": two_boxes_scene, "door": door_scene, "drawers": drawers_scene}


def paint_first_image(tracks, labels_source, scene):
    """A first-frame image: each pixel takes the body color of the nearest feature.

    (Stands in for a rendered frame, for the color predictor: regions follow
    the bodies' projections; pixels far from every feature are white.)
    """
    from scipy.spatial import cKDTree

    width, height = tracks.image_size
    p0 = tracks.uv[:, 0]
    ok = tracks.valid[:, 0]
    tree = cKDTree(p0[ok])
    yy, xx = np.mgrid[0:height, 0:width]
    dist, nn = tree.query(np.c_[xx.ravel(), yy.ravel()])
    colors = np.array([b.color for b in scene.bodies], dtype=np.uint8)
    image = colors[labels_source[ok][nn]].reshape(height, width, 3)
    image[(dist > 25).reshape(height, width)] = 255
    return image


def make_sequence(name, seed, *, num_frames=120, per_body=None, bad=0.1, lost=0.1, with_xyz=False):
    rng = np.random.default_rng(seed)
    kwargs = {} if per_body is None else {"per_body": per_body}
    scene = SCENES[name](rng, **kwargs)
    motion = synthetic.random_motion(scene, rng, num_frames=num_frames)
    seq = synthetic.generate(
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
    image = paint_first_image(seq.tracks, seq.source_body, scene)
    return seq, image


def evaluate(seq, seg):
    good = seq.labels >= 0
    ari = adjusted_rand_index(seq.labels[good], seg.labels[good])
    kept = float(np.mean(seg.labels[good] >= 0))
    return seg.num_bodies, len(seq.body_names), ari, kept


def accuracy_table(seeds, num_frames):
    names = ("relative_motion", "short_distance", "long_distance", "color", "triangulation")
    variants = {
        name: ((p,), (), None)
        for name, p in zip((*names, "fundamental"), DEFAULT_PREDICTORS, strict=True)
    }
    # E's first version (no sparse-cluster drop, 3 polish passes): the "before" row.
    before = SegmentationConfig(polish_passes=3, drop_sparse_clusters=False)
    variants["all six, before (E)"] = (DEFAULT_PREDICTORS, DEFAULT_BASELINE, before)
    variants["all six"] = (DEFAULT_PREDICTORS, DEFAULT_BASELINE, None)
    variants["all six, no baseline"] = (DEFAULT_PREDICTORS, (), None)
    # The rgbd pipeline: the same scenes and motions with depth (1 mm noise).
    variants["six + rigid 3-D (rgbd)"] = (RGBD_PREDICTORS, DEFAULT_BASELINE, None)
    print(
        f"\nAccuracy: {len(seeds)} seeds per scene, {num_frames} frames, noise 0.5 px, "
        "10% bad, 10% lost features. A predictor alone is clustered with per-pair densities "
        "(no baseline); 'all six' uses the distance predictors as the baseline (capacity). "
        "'before (E)': without the sparse-cluster drop, 3 polish passes. "
        "'bad bodies': clusters made mostly of bad features, summed over seeds. "
        "'(rgbd)': the same scene and motion with depth (1 mm noise)."
    )
    print(
        f"{'scene':<10} {'predictors':<21} {'bodies found/true':>18} {'ARI':>6} {'kept':>6} "
        f"{'bad bodies':>10}"
    )
    for scene in SCENES:
        runs = [make_sequence(scene, s, num_frames=num_frames) for s in seeds]
        rgbd_runs = [make_sequence(scene, s, num_frames=num_frames, with_xyz=True) for s in seeds]
        for vname, (preds, baseline, config) in variants.items():
            rows = []
            bad_bodies = 0
            for seq, image in rgbd_runs if vname.endswith("(rgbd)") else runs:
                seg = segment_rigid_bodies(
                    seq.tracks,
                    predictors=preds,
                    baseline=baseline,
                    config=config,
                    image=image,
                    rng=np.random.default_rng(0),
                )
                rows.append(evaluate(seq, seg))
                bad_bodies += sum(
                    int(np.mean(seq.labels[seg.labels == c] < 0) > 0.5)
                    for c in range(seg.num_bodies)
                )
            found = "/".join(str(r[0]) for r in rows)
            true = rows[0][1]
            ari = np.mean([r[2] for r in rows])
            kept = np.mean([r[3] for r in rows])
            print(
                f"{scene:<10} {vname:<21} {found + ' of ' + str(true):>18} {ari:6.3f} {kept:6.2f} "
                f"{bad_bodies:>10}",
                flush=True,
            )


def timing_table(num_features=500, num_frames=300, thesis_hypotheses=True):
    rng_seed = 7
    seq, image = make_sequence(
        "two_boxes", rng_seed, num_frames=num_frames, per_body=num_features // 3 + 10
    )
    tracks = seq.tracks.subset(np.arange(min(num_features, seq.tracks.num_features)))
    import dataclasses

    tracks = dataclasses.replace(tracks, first_image=image)
    print(
        f"\nTiming: {tracks.num_features} features x {tracks.num_frames} frames "
        "(shared 2-core machine under load from other jobs: wall times are inflated and noisy)"
    )
    print(f"{'step':<40} {'wall s':>8} {'cpu s':>8}")
    clock = {}

    def timed(label, f, *args, **kwargs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = f(*args, **kwargs)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        clock[label] = cpu
        print(f"{label:<40} {wall:8.2f} {cpu:8.2f}", flush=True)
        return out

    rows = [
        ("relative motion", relative_motion),
        ("short distance", short_distance),
        ("long distance", long_distance),
        ("color segmentation (incl. Felzenszwalb)", color_segmentation),
        ("triangulation", triangulation),
        (f"fundamental matrix, {JLinkageConfig().num_hypotheses} hypotheses", fundamental_matrix),
    ]
    if thesis_hypotheses:
        rows.append(
            (
                "fundamental matrix, 500,000 hypotheses",
                functools.partial(
                    fundamental_matrix, config=JLinkageConfig(num_hypotheses=500_000)
                ),
            )
        )
    mats = {}
    for label, f in rows:
        mats[label] = timed(label, f, tracks, rng=np.random.default_rng(0))
    W = np.ones_like(mats["relative motion"])
    for label, _ in rows[:6]:
        W = W * mats[label]
    np.fill_diagonal(W, 0.0)
    C = mats["short distance"] * mats["long distance"]
    np.fill_diagonal(C, 0.0)
    timed(
        "clustering (recursive min-cut)",
        cluster_affinity,
        W,
        capacity=C,
        config=ClusteringConfig(min_size=8),
    )
    seg = timed(
        "whole segment_rigid_bodies (defaults)",
        segment_rigid_bodies,
        tracks,
        rng=np.random.default_rng(0),
    )
    print(f"  -> {seg.message}")
    # The rgbd pipeline: the same scene with depth, then shape/motion and kinematics.
    seq3, image3 = make_sequence(
        "two_boxes", rng_seed, num_frames=num_frames, per_body=num_features // 3 + 10, with_xyz=True
    )
    tracks3 = seq3.tracks.subset(np.arange(min(num_features, seq3.tracks.num_features)))
    tracks3 = dataclasses.replace(tracks3, first_image=image3)
    timed("rigid motion 3-D (rgbd)", rigid_motion_3d, tracks3, rng=np.random.default_rng(0))
    seg3 = timed(
        "whole segment_rigid_bodies (rgbd)",
        segment_rigid_bodies,
        tracks3,
        predictors=RGBD_PREDICTORS,
        rng=np.random.default_rng(0),
    )
    print(f"  -> {seg3.message}")
    motions = {}
    for mode, tr in (("rgbd", tracks3), ("monocular", tracks)):
        s_m = seg3 if mode == "rgbd" else seg
        motions[mode] = timed(
            f"shape and motion ({mode})", estimate_shape_and_motion, tr, s_m, mode=mode
        )
        timed(
            f"kinematic structure ({mode})",
            analyze_kinematic_structure,
            motions[mode],
            feature_ids=tr.ids,
        )
    for mode, seg_label in (
        ("rgbd", "whole segment_rigid_bodies (rgbd)"),
        ("monocular", "whole segment_rigid_bodies (defaults)"),
    ):
        total = (
            clock[seg_label]
            + clock[f"shape and motion ({mode})"]
            + clock[f"kinematic structure ({mode})"]
        )
        print(f"{'whole analysis, cpu (' + mode + ')':<40} {'':>8} {total:8.2f}")


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=3, help="scenes per kind")
    parser.add_argument("--frames", type=int, default=120, help="frames per accuracy scene")
    parser.add_argument("--quick", action="store_true", help="skip the 500,000-hypothesis timing")
    parser.add_argument("--timing-only", action="store_true", help="skip the accuracy table")
    args = parser.parse_args()
    if not args.timing_only:
        accuracy_table(list(range(args.seeds)), args.frames)
    timing_table(thesis_hypotheses=not args.quick)


if __name__ == "__main__":
    main()
