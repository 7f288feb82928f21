"""Benchmark of the 3-D rigid-body segmentation on recorded simulated catalog scenes.

Each catalog scene is recorded once (:mod:`diagrams.recording`: the arm pushes every
joint, aimed with ground truth; LK features are tracked in the rendered images) and
cached in ``out/recordings/``. The segmentation (:func:`perception.segmentation.
segment_rigid_bodies`) then runs with each predictor alone and with all six together
(like thesis Figures 7.10 and 7.11), with the metric rigid-motion predictor of the rgbd
pipeline alone (``rigid 3-D``, :func:`perception.predictors.rigid_motion_3d`) and with
the six and it together (``six + rigid 3-D``, what the rgbd pipeline runs); the rows
with the 3-D predictor also run the rigid-motion merge/drop
(:func:`perception.segmentation.merge_rigid_clusters`), the image-only rows do not.
The table prints per scene and predictor set:

* ``found/true``: clusters found vs true bodies. The true bodies are the *moving
  groups* of the recording (:meth:`~diagrams.recording.Recording.moving_groups`): bodies
  that did not move relative to each other count as one, and everything fixed to the
  world, table and distractors included, is one static body;
* ``ARI``: adjusted Rand index of the labels against the true groups, over the kept
  features whose true label is consistent (the label image under the feature shows
  the same body in >= 90 % of its frames); true groups with fewer than 8 such features
  (the smallest cluster the segmentation keeps) are left out of the count and the ARI;
* ``ARI off-axis``: the same without the features that no motion can assign
  (:func:`benchmarks.common.axis_ambiguous`: another group's true motion carries them
  within 5 mm of their own group's in every frame, i.e. they lie on a joint axis);
  ``axis`` is how many such features the scene has;
* ``kept``: the share of those features the segmentation kept (not discarded);
* ``missed``: true bodies with no cluster whose majority is theirs;
* the rows ``rigid 3-D before`` and ``six+rigid before``: the rgbd rows without the
  depth-jump rule and with a fixed merge tolerance (see ``BEFORE_ROWS``);
* ``s``: seconds of the clustering (the predictor matrices are computed once per scene
  and timed in the second table).

Perception never reads the ground truth; it is used here to aim the pushes and to score.
Timings are on a 2-core machine shared with other jobs: read them as rough.

Usage::

    .venv/bin/python benchmarks/sim_segmentation.py [--objects all|thesis|laptop,drawers] \
        [--width 640 --height 480] [--refresh] [--cached-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import (  # noqa: E402
    THESIS_SCENES,
    adjusted_rand_index,
    axis_ambiguous,
    format_table,
    load_recordings,
    majority_group,
)
from diagrams.objects import object_names  # noqa: E402
from diagrams.recording import DEFAULT_CACHE_DIR  # noqa: E402
from perception.predictors import (  # noqa: E402
    color_segmentation,
    fundamental_matrix,
    long_distance,
    relative_motion,
    rigid_motion_3d,
    short_distance,
    triangulation,
)
from perception.rgbd import drop_depth_jumps  # noqa: E402
from perception.segmentation import SegmentationConfig, segment_rigid_bodies  # noqa: E402

PREDICTORS = (
    ("relative motion", relative_motion),
    ("short distance", short_distance),
    ("long distance", long_distance),
    ("color", color_segmentation),
    ("triangulation", triangulation),
    ("fundamental", fundamental_matrix),
)

#: The metric predictor of the rgbd pipeline (reads the depth points).
RIGID_3D = ("rigid 3-D", rigid_motion_3d)

#: Rows whose predictors read depth: the rigid-motion merge/drop runs after the clustering.
RGBD_ROWS = ("rigid 3-D", "six + rigid 3-D")

#: The rgbd rows without session 3's changes (``depth_jump_m=0``,
#: ``rigid_merge_relative=0``, ``sparse_drop_with_merge=True``; two cannot be switched
#: off: points without motion evidence left out of the merge's shares, and the
#: reassignment's fixed tolerance, which was the only one before).
BEFORE_ROWS = ("rigid 3-D before", "six+rigid before")


def _cached(name, matrix):
    def predictor(tracks, *, rng=None):
        if matrix.shape != (tracks.num_features,) * 2:
            raise ValueError(f"{name}: cached for {matrix.shape[0]} features")
        return matrix

    predictor.__name__ = name.replace(" ", "_")
    return predictor


def evaluate_scene(recording, *, consistency: float = 0.9, seed: int = 0, min_size: int = 8):
    """Segments one recording with every predictor set.

    Returns:
        (rows, timing): table rows (predictor set, found/true, ARI, ARI off-axis, axis,
        kept, missed, s) and
        predictor name -> seconds.
    """
    tracks = recording.tracks
    usable = np.flatnonzero(tracks.valid.sum(axis=1) >= 2)
    sub = tracks.subset(usable)
    truth = recording.true_groups()[usable]
    good = recording.label_consistency()[usable] >= consistency
    on_axis = axis_ambiguous(recording)[usable]
    # A true body with fewer consistently labelled features than the segmentation's
    # smallest cluster (8) cannot be found by design: it is left out of the count and
    # of the ARI (e.g. two stray table features in the shelf scene).
    values, counts = np.unique(truth[good], return_counts=True)
    present = {int(v) for v, c in zip(values, counts, strict=True) if c >= min_size}
    good &= np.isin(truth, list(present))
    num_true = len(present)
    matrices, timing = {}, {}
    # segment_rigid_bodies forgets the depth after a jump before its predictors run;
    # the 3-D predictor is cached on the same tracks (and on the raw ones for the
    # rows without the rule).
    clean = drop_depth_jumps(sub)
    for name, p in (*PREDICTORS, RIGID_3D):
        t0 = time.perf_counter()
        matrices[name] = p(clean if name == RIGID_3D[0] else sub, rng=np.random.default_rng(seed))
        timing[name] = time.perf_counter() - t0
    matrices["raw rigid 3-D"] = RIGID_3D[1](sub, rng=np.random.default_rng(seed))
    wrapped = {name: _cached(name, m) for name, m in matrices.items()}
    variants = [(name, (wrapped[name],), ()) for name, _ in PREDICTORS]
    six = tuple(wrapped[name] for name, _ in PREDICTORS)
    distance = (wrapped["short distance"], wrapped["long distance"])
    variants.append(("all six", six, distance))
    variants.append(("rigid 3-D", (wrapped["rigid 3-D"],), ()))
    variants.append(("six + rigid 3-D", (*six, wrapped["rigid 3-D"]), distance))
    variants.append(("rigid 3-D before", (wrapped["raw rigid 3-D"],), ()))
    variants.append(("six+rigid before", (*six, wrapped["raw rigid 3-D"]), distance))
    rows = []
    for label, preds, baseline in variants:
        # The image-only rows never see depth; the rgbd rows run the rigid merge.
        config = SegmentationConfig(rigid_merge=label in RGBD_ROWS or label in BEFORE_ROWS)
        if label in BEFORE_ROWS:
            config = dataclasses.replace(
                config, depth_jump_m=0.0, rigid_merge_relative=0.0, sparse_drop_with_merge=True
            )
        t0 = time.perf_counter()
        seg = segment_rigid_bodies(
            sub,
            predictors=preds,
            baseline=baseline,
            config=config,
            rng=np.random.default_rng(seed),
        )
        seconds = time.perf_counter() - t0
        kept = seg.labels >= 0
        sel = good & kept
        ari = adjusted_rand_index(truth[sel], seg.labels[sel]) if sel.any() else float("nan")
        off = sel & ~on_axis
        ari_off = adjusted_rand_index(truth[off], seg.labels[off]) if off.any() else float("nan")
        owners = {
            majority_group(truth, np.flatnonzero(seg.labels == b))[0] for b in range(seg.num_bodies)
        }
        missed = num_true - len(owners & present)
        rows.append(
            [
                label,
                f"{seg.num_bodies}/{num_true}",
                f"{ari:.3f}",
                f"{ari_off:.3f}",
                str(int(np.sum(good & on_axis))),
                f"{np.mean(kept[good]):.2f}",
                str(missed),
                f"{seconds:.1f}",
            ]
        )
    return rows, timing, sub


HEADER = [
    "scene",
    "predictors",
    "found/true",
    "ARI",
    "ARI off-axis",
    "axis",
    "kept",
    "missed",
    "s",
]


def _success(row, ari_column: str = "ARI") -> bool:
    """The issue's goal for one table row: ARI >= 0.95, found == true, no body missed."""
    cell = dict(zip(HEADER, row, strict=True))
    found, true = cell["found/true"].split("/")
    return float(cell[ari_column]) >= 0.95 and found == true and cell["missed"] == "0"


def main(argv=None) -> int:
    """Records or loads the scenes, prints the accuracy and timing tables."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--objects",
        default="thesis",
        help="comma-separated catalog objects, 'thesis' (the ten 3-D scenes) or 'all' (every "
        "catalog object but the parametric planar_chain, which the four thesis chains cover)",
    )
    parser.add_argument("--width", type=int, default=640, help="camera width, px")
    parser.add_argument("--height", type=int, default=480, help="camera height, px")
    parser.add_argument("--refresh", action="store_true", help="record again")
    parser.add_argument(
        "--cached-only", action="store_true", help="skip scenes without a cached recording"
    )
    args = parser.parse_args(argv)
    if args.objects == "thesis":
        names = list(THESIS_SCENES)
    elif args.objects == "all":
        names = [n for n in object_names() if n != "planar_chain"]  # the chains cover it
    else:
        names = [n.strip() for n in args.objects.split(",") if n.strip()]
    header = HEADER
    timing_rows = []
    all_rows = []
    for name in names:
        cached = DEFAULT_CACHE_DIR / f"{name}_{args.width}x{args.height}.npz"
        if args.cached_only and not cached.is_file():
            print(f"{name}: no cached recording, skipped")
            continue
        recordings = load_recordings(
            [name], width=args.width, height=args.height, refresh=args.refresh
        )
        if name not in recordings:
            continue
        rec = recordings[name]
        rows, timing, sub = evaluate_scene(rec)
        rows = [[name] + r for r in rows]
        all_rows += rows
        print(format_table(header, rows), flush=True)
        timing_rows.append(
            [name, str(sub.num_features), str(sub.num_frames)]
            + [f"{timing[n]:.2f}" for n, _ in (*PREDICTORS, RIGID_3D)]
        )
    print(
        format_table(
            header,
            all_rows,
            title=(
                f"\nSegmentation on recorded catalog scenes ({args.width}x{args.height}); true "
                "bodies = moving groups (static world = one body); ARI over kept features "
                "with a consistent true label."
            ),
        )
    )
    print()
    for label in ("all six", "six + rigid 3-D", "rigid 3-D", *BEFORE_ROWS):
        rows = [r for r in all_rows if r[1] == label]
        ok = [r for r in rows if _success(r)]
        print(f"{label}: ARI >= 0.95, right number of bodies, none missed: {len(ok)}/{len(rows)}")
        ok = [r for r in rows if _success(r, "ARI off-axis")]
        print(f"{label}: the same with the off-axis ARI: {len(ok)}/{len(rows)}")
    for label, _ in PREDICTORS:
        alone = [r for r in all_rows if r[1] == label]
        ok = [r for r in alone if _success(r)]
        print(f"{label} alone: {len(ok)}/{len(alone)}")
    print(
        format_table(
            ["scene", "features", "frames"] + [n for n, _ in (*PREDICTORS, RIGID_3D)],
            timing_rows,
            title="\nPredictor time, s (shared, loaded 2-core machine: rough)",
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
