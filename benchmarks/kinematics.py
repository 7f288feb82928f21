"""Benchmark of shape/motion + kinematic structure + the SDF model on the ten thesis scenes.

Each of the ten 3-D scenes of thesis chapter 10 is recorded once with scripted pushes
(:mod:`diagrams.recording`, aimed with ground truth; cached in ``out/recordings/``).
Then, as perception would: the segmentation (all six predictors), shape and motion per
body in ``rgbd`` and in ``monocular`` mode, the kinematic structure, and the SDFormat
model written to ``out/models/<segmentation>/<mode>/`` and parsed back into a ``MultibodyPlant``.

Printed per scene and mode (like thesis Tables 10.1-10.10): for every pair of found
bodies, the four merged confidences (rigid, prismatic, revolute, disconnected), the
chosen type and the true type. A found body is named after the true *moving group*
most of its features lie on (``static``: everything fixed to the world, and bodies
that did not move relative to it in the recording). Then a summary per mode:

* structures correct: the found bodies map one-to-one onto the true moving groups
  (those with >= 8 consistently labelled features), every tree joint has the true
  type of its two groups, and every true revolute/prismatic joint is a tree joint;
* joints right: true revolute/prismatic joints found as a tree joint of that type;
* axis orientation error (degrees) and revolute axis position error (mm: distance
  between the estimated and the true axis lines); monocular models are first scaled by
  the median ratio of the depth-measured to the model distances from the camera of the
  joint's child body's first-frame points (evaluation only; per child, since the
  children of a static body are each up to their own scale);
* joint range error: the observed range vs the true range of the recording over the
  frames where the joint coordinate was estimated (deg / mm);
* round-trip RMS: the SDF model parsed into a MultibodyPlant, set to the estimated joint
  coordinates (free bodies to their estimated poses) frame by frame, its points projected
  into the image vs the tracked features, pixels;
* the time of each stage.

Segmentation: ``--segmentation perceived`` runs the segmenter (the six image predictors
in monocular mode; with depth, in rgbd mode, also its metric 3-D predictor,
``perception.segmentation.RGBD_PREDICTORS``);
``--segmentation truth`` labels the features with the recording's ground truth (the true
moving group of the body under each feature; features whose label changes and groups with
fewer than 8 features discarded) - evaluation only, clearly labelled in every table, so
that the errors of shape/motion and kinematics are told apart from the segmentation's;
``both`` (the default) prints both.

Timings are on a 2-core machine shared with other jobs: read them as rough.

Usage::

    .venv/bin/python benchmarks/kinematics.py [--objects laptop,drawers] [--width 640 --height 480]
        [--segmentation perceived|truth|both] [--modes rgbd,monocular]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import (  # noqa: E402
    THESIS_SCENES,
    axis_angle_deg,
    format_table,
    group_names,
    line_distance,
    load_recordings,
    majority_group,
    true_relation,
)
from perception.evidence import JOINT_TYPES, Segmentation
from perception.kinematics import analyze_kinematic_structure
from perception.object_model import joint_name, link_name, write_object_model
from perception.segmentation import (
    DEFAULT_PREDICTORS,
    RGBD_PREDICTORS,
    segment_rigid_bodies,
)
from perception.shape_motion import estimate_shape_and_motion

MODES = ("rgbd", "monocular")
SHORT = {"rigid": "R", "prismatic": "P", "revolute": "V", "disconnected": "D"}


SEGMENTATIONS = ("perceived", "truth")


def truth_segmentation(recording, *, min_features: int = 8) -> Segmentation:
    """The ground-truth segmentation of a recording (evaluation only, never perception).

    Each feature is labelled with the true moving group of the body it shows
    (:meth:`diagrams.recording.Recording.true_groups`; everything fixed to the world is
    one group). Features whose label is inconsistent over the recording (< 90% of their
    valid frames show their first body: they slid over an edge) are discarded (-1), and
    so are groups with fewer than ``min_features`` consistent features (the segmenter's
    own minimum cluster size). This separates the errors of shape/motion and kinematics
    from those of the segmentation.

    Args:
        recording: a :class:`diagrams.recording.Recording`.
        min_features: fewest features a group keeps.

    Returns:
        A ``Segmentation`` over ``recording.tracks.ids``, bodies numbered by group id.
    """
    groups = recording.true_groups()
    consistent = recording.label_consistency() >= 0.9
    labels = np.full(groups.shape, -1, dtype=np.int64)
    kept = [
        g
        for g in np.unique(groups[consistent])
        if np.sum(consistent & (groups == g)) >= min_features
    ]
    for k, g in enumerate(kept):
        labels[consistent & (groups == g)] = k
    return Segmentation(
        feature_ids=recording.tracks.ids,
        labels=labels,
        num_bodies=len(kept),
        message=f"ground truth: {len(kept)} bodies from {int(np.sum(labels >= 0))} features",
    )


def _rows_of_ids(tracks, ids) -> np.ndarray:
    index = {int(i): k for k, i in enumerate(tracks.ids)}
    return np.array([index[int(i)] for i in ids if int(i) in index], dtype=np.int64)


def _monocular_scale(model, tracks, body_ids=None) -> float:
    """Robust factor from the model's camera-frame points to the depth-measured ones.

    The median over the points of the ratio of their distances from the camera (a few
    features of unobservable depth must not set the scale, as they would in a
    least-squares fit). Over the bodies ``body_ids`` (default: the bodies that moved; a
    static body's depth is not observable from a static camera and says nothing).
    """
    X_CW = np.linalg.inv(tracks.X_WC) if model.frame == "world" else np.eye(4)
    if body_ids is None:
        body_ids = {b.id for b in model.bodies if not b.static} or {b.id for b in model.bodies}
    ratios = []
    for b in model.bodies:
        if b.id not in body_ids:
            continue
        keep = b.feature_ids >= 0
        rows = _rows_of_ids(tracks, b.feature_ids[keep])
        if rows.size == 0 or tracks.xyz is None:
            continue
        pts = b.points[keep][: rows.size]
        p_model = pts @ X_CW[:3, :3].T + X_CW[:3, 3]
        first = np.argmax(tracks.valid[rows], axis=1)
        p_true = tracks.xyz[rows, first]
        ok = np.all(np.isfinite(p_true), axis=1) & (np.linalg.norm(p_model, axis=1) > 0)
        ratios.append(np.linalg.norm(p_true[ok], axis=1) / np.linalg.norm(p_model[ok], axis=1))
    ratios = np.concatenate(ratios) if ratios else np.zeros(0)
    return float(np.median(ratios)) if ratios.size else 1.0


def _scaled_point(point, scale, model, tracks):
    if model.frame != "world":
        return scale * point
    X_CW = np.linalg.inv(tracks.X_WC)
    p_C = X_CW[:3, :3] @ point + X_CW[:3, 3]
    return tracks.X_WC[:3, :3] @ (scale * p_C) + tracks.X_WC[:3, 3]


def _base_poses(model, estimate, motions, tracks) -> dict:
    """Estimated poses (model frame) of the bodies no joint moves."""
    joints = {j.child: j for j in model.joints}
    by_body = {bm.body: bm for bm in motions.bodies}
    out = {}
    for b in model.bodies:
        j = joints.get(b.id)
        needs = j is None or j.type == "disconnected"
        if not needs or (b.id == model.root and model.root != -1) or b.static:
            continue
        members = estimate.merged.get(b.id, (b.id,))
        bm = by_body.get(members[0])
        if bm is None or not bm.ok:
            continue
        X = np.array(bm.poses, dtype=float)
        X[:, :3, 3] *= float(estimate.scales.get(b.id, 1.0))
        if model.frame == "world":
            X_WC = tracks.X_WC
            X = X_WC[None] @ X @ np.linalg.inv(X_WC)[None]
        X[~np.all(np.isfinite(X), axis=(1, 2))] = np.eye(4)
        out[b.id] = X
    return out


def sdf_round_trip(model, estimate, motions, tracks, directory: Path, name: str, *, every=3):
    """Writes the SDF, parses it into a plant, replays the frames; RMS pixel error.

    Returns:
        (rms_px, num_points, sdf_path).
    """
    path = write_object_model(model, directory, name=name)
    plant = MultibodyPlant(0.0)
    instance = Parser(plant).AddModels(str(path))[0]
    plant.Finalize()
    context = plant.CreateDefaultContext()
    base = _base_poses(model, estimate, motions, tracks)
    X_CW = np.linalg.inv(tracks.X_WC) if model.frame == "world" else np.eye(4)
    K = tracks.K
    sq, count = 0.0, 0
    rows = {}
    for b in model.bodies:
        keep = b.feature_ids >= 0
        rows[b.id] = (_rows_of_ids(tracks, b.feature_ids[keep]), b.points[keep])
    for t in range(0, tracks.num_frames, every):
        for j in model.joints:
            if j.type not in ("revolute", "prismatic") or j.q is None:
                continue
            joint = plant.GetJointByName(joint_name(j.parent, j.child), instance)
            q = float(np.nan_to_num(j.q[t]))
            joint.set_angle(context, q) if j.type == "revolute" else joint.set_translation(
                context, q
            )
        for b_id, X in base.items():
            body = plant.GetBodyByName(link_name(b_id), instance)
            if body.is_floating_base_body():
                plant.SetFreeBodyPose(context, body, RigidTransform(X[t]))
        for b in model.bodies:
            r, pts = rows[b.id]
            if r.size == 0:
                continue
            X_WB = plant.EvalBodyPoseInWorld(
                context, plant.GetBodyByName(link_name(b.id), instance)
            ).GetAsMatrix4()
            p = pts[: r.size] @ X_WB[:3, :3].T + X_WB[:3, 3]
            p_C = p @ X_CW[:3, :3].T + X_CW[:3, 3]
            uvw = p_C @ K.T
            uv = uvw[:, :2] / uvw[:, 2:3]
            ok = tracks.valid[r, t]
            d = uv[ok] - tracks.uv[r[ok], t]
            sq += float(np.sum(d**2))
            count += int(ok.sum())
    return (float(np.sqrt(sq / count)) if count else float("nan")), count, path


def evaluate(recording, seg, mode: str, out_dir: Path):
    """Runs shape/motion, structure and the SDF round trip for one mode; scores it."""
    tracks = recording.tracks
    groups = recording.moving_groups()
    names = group_names(recording, groups)
    truth_g = recording.true_groups()
    consistent = recording.label_consistency() >= 0.9
    timing = {}
    t0 = time.perf_counter()
    motions = estimate_shape_and_motion(tracks, seg, mode=mode)
    timing["shape/motion"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    estimate = analyze_kinematic_structure(motions, feature_ids=tracks.ids)
    timing["kinematics"] = time.perf_counter() - t0
    model = estimate.model
    # True groups with enough consistently labelled features to be found at all.
    counts = np.unique(truth_g[consistent], return_counts=True)
    present = [g for g, c in zip(*counts, strict=True) if c >= 8]
    true_joints = {}
    for a in present:
        for b in present:
            if a < b:
                kind, jt = true_relation(recording, groups, a, b)
                if kind in ("revolute", "prismatic"):
                    true_joints[frozenset((a, b))] = (kind, jt)
    result = dict(timing=timing, pairs=[], joints=[], structure=False, message=model.message)
    if not model.ok:
        result["joints"] = [
            dict(name=jt.name, type=kind, right=False, conf=np.nan)
            for kind, jt in true_joints.values()
        ]
        return result
    body_group, body_name = {}, {}
    for b in model.bodies:
        rows = _rows_of_ids(tracks, b.feature_ids[b.feature_ids >= 0])
        rows = rows[consistent[rows]] if rows.size else rows
        g, share = majority_group(truth_g, rows)
        g = 0 if b.static else g
        body_group[b.id] = g
        body_name[b.id] = f"{b.id}:{names.get(g, '?')}"
    for (i, j), fit in sorted(estimate.pair_fits.items()):
        true_type, _ = true_relation(recording, groups, body_group[i], body_group[j])
        result["pairs"].append(
            [body_name[i], body_name[j]]
            + [f"{c:.3f}" for c in fit.confidences]
            + [str(fit.type), true_type]
        )
    scale = _monocular_scale(model, tracks) if mode == "monocular" else 1.0
    mapped = sorted(body_group.values())
    bijective = mapped == sorted(present)
    tree_ok = True
    found = {}
    for j in model.joints:
        if j.parent == -1 or j.child == -1:
            continue
        ga, gb = body_group[j.parent], body_group[j.child]
        kind, _ = true_relation(recording, groups, ga, gb)
        if kind != j.type:
            tree_ok = False
        found[frozenset((ga, gb))] = j
    for key, (kind, jt) in true_joints.items():
        j = found.get(key)
        right = j is not None and j.type == kind
        tree_ok &= right
        # The confidence of the TRUE type for this pair (as the thesis's tables are read).
        row = dict(name=jt.name, type=kind, right=right, conf=np.nan)
        if j is not None:
            row["conf"] = float(j.confidences[JOINT_TYPES.index(kind)])
        if right:
            row["orient_deg"] = axis_angle_deg(j.axis, jt.axis_W)
            sign = 1.0 if float(j.axis @ jt.axis_W) >= 0 else -1.0
            k = recording.joint_names.index(jt.name)
            q_true = recording.joint_q[k] - recording.joint_q[k, 0]
            # Over the frames where the joint was observed (a box flap that turns over
            # past 60 degrees loses all its features: the rest cannot be observed).
            if j.q is not None and np.any(np.isfinite(j.q)):
                q_true = np.where(np.isfinite(np.asarray(j.q, dtype=float)), q_true, np.nan)
            true_range = np.array([np.nanmin(q_true), np.nanmax(q_true)])
            # Monocular: each jointed child is up to its own scale (a joint to a static
            # body does not fix it): the child's least-squares factor to the depth.
            if mode == "monocular":
                scale = _monocular_scale(model, tracks, {j.child})
            est = np.asarray(j.q_range, dtype=float)
            if kind == "prismatic":
                est = est * scale
            est = est if sign > 0 else -est[::-1]
            unit = 180 / np.pi if kind == "revolute" else 1000.0
            row["range_err"] = float(np.max(np.abs(est - true_range)) * unit)
            if kind == "revolute":
                point = _scaled_point(np.asarray(j.point), scale, model, tracks)
                row["pos_mm"] = 1000 * line_distance(point, j.axis, jt.point_W, jt.axis_W)
        result["joints"].append(row)
    result["structure"] = bool(bijective and tree_ok)
    result["bodies"] = f"{len(model.bodies)}/{len(present)}"
    chosen = [
        float(j.confidences[JOINT_TYPES.index(j.type)])
        for j in model.joints
        if j.parent != -1 and j.child != -1
    ]
    result["min_conf"] = min(chosen) if chosen else float("nan")
    t0 = time.perf_counter()
    try:
        rms, count, path = sdf_round_trip(
            model, estimate, motions, tracks, out_dir / mode, recording.object_name
        )
        result["rms_px"] = rms
        result["sdf"] = str(path)
    except (RuntimeError, ValueError) as e:
        result["rms_px"] = float("nan")
        result["message"] = f"SDF round trip failed: {e}"
    timing["sdf round trip"] = time.perf_counter() - t0
    return result


def _median(values) -> str:
    v = [x for x in values if np.isfinite(x)]
    return f"{np.median(v):.2f} (max {np.max(v):.2f}, n={len(v)})" if v else "-"


def main(argv=None) -> int:
    """Records or loads the scenes and prints the tables."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--objects", default="thesis", help="comma-separated scenes or 'thesis'")
    parser.add_argument("--width", type=int, default=640, help="camera width, px")
    parser.add_argument("--height", type=int, default=480, help="camera height, px")
    parser.add_argument("--refresh", action="store_true", help="record again")
    parser.add_argument("--out", default="out/models", help="where the SDF models go")
    parser.add_argument(
        "--segmentation",
        choices=(*SEGMENTATIONS, "both"),
        default="both",
        help="'perceived' (the segmenter), 'truth' (ground-truth labels of the recording: "
        "evaluation only, to separate segmentation errors from these stages) or both",
    )
    parser.add_argument(
        "--modes", default=",".join(MODES), help="comma-separated modes (rgbd, monocular)"
    )
    args = parser.parse_args(argv)
    names = (
        list(THESIS_SCENES)
        if args.objects == "thesis"
        else [n.strip() for n in args.objects.split(",") if n.strip()]
    )
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    for m in modes:
        if m not in MODES:
            parser.error(f"--modes: expected a subset of {MODES}, got {m!r}")
    kinds = SEGMENTATIONS if args.segmentation == "both" else (args.segmentation,)
    out_dir = Path(args.out)
    results = {(k, m): {} for k in kinds for m in modes}
    seg_time = {}
    for name in names:
        recordings = load_recordings(
            [name], width=args.width, height=args.height, refresh=args.refresh
        )
        if name not in recordings:
            continue
        rec = recordings[name]
        for kind in kinds:
            segs = {}
            for mode in modes:
                # Perceived: with depth (rgbd) the segmenter also gets its metric 3-D
                # predictor (RGBD_PREDICTORS); monocular perception has the image only.
                key = "truth" if kind == "truth" else mode
                if key not in segs:
                    t0 = time.perf_counter()
                    if kind == "truth":
                        seg = truth_segmentation(rec)
                    else:
                        predictors = RGBD_PREDICTORS if mode == "rgbd" else DEFAULT_PREDICTORS
                        seg = segment_rigid_bodies(
                            rec.tracks, predictors=predictors, rng=np.random.default_rng(0)
                        )
                    segs[key] = (seg, time.perf_counter() - t0)
            print(
                f"\n=== {name} [{kind} segmentation]: {rec.tracks.num_features} features x "
                f"{rec.tracks.num_frames} frames; pushes "
                f"{[p.get('used') + ' ' + p.get('moved', '') for p in rec.pushes]}; "
                + "; ".join(f"segmentation ({k}): {v[0].message}" for k, v in segs.items()),
                flush=True,
            )
            for mode in modes:
                seg, seg_s = segs["truth" if kind == "truth" else mode]
                seg_time[(kind, mode, name)] = seg_s
                r = evaluate(rec, seg, mode, out_dir / kind)
                results[(kind, mode)][name] = r
                header = [
                    "body 1",
                    "body 2",
                    "rigid",
                    "prism.",
                    "revol.",
                    "disc.",
                    "chosen",
                    "true",
                ]
                print(
                    format_table(
                        header,
                        r["pairs"] or [["-"] * len(header)],
                        title=f"[{mode}, {kind} segmentation] {name}: structure "
                        + ("correct" if r["structure"] else "WRONG")
                        + (f" ({r['message']})" if r.get("message") else ""),
                    ),
                    flush=True,
                )
    for (kind, mode), rs in results.items():
        joints = [j for r in rs.values() for j in r["joints"]]
        print(
            f"\n--- summary, {mode} mode, {kind.upper()} segmentation"
            + (" (ground-truth labels: evaluation only)" if kind == "truth" else "")
            + f" ({args.width}x{args.height}) ---"
        )
        rows = []
        for name, r in rs.items():
            rows.append(
                [
                    name,
                    r.get("bodies", "-"),
                    "yes" if r["structure"] else "NO",
                    f"{sum(j['right'] for j in r['joints'])}/{len(r['joints'])}",
                    " ".join(
                        f"{j['name']}={j['conf']:.3f}"
                        for j in r["joints"]
                        if np.isfinite(j["conf"])
                    )
                    or "-",
                    f"{r.get('min_conf', float('nan')):.3f}",
                    f"{r.get('rms_px', float('nan')):.2f}",
                    f"{seg_time[(kind, mode, name)]:.1f}",
                    f"{r['timing']['shape/motion']:.1f}",
                    f"{r['timing']['kinematics']:.1f}",
                    f"{r['timing'].get('sdf round trip', float('nan')):.1f}",
                ]
            )
        print(
            format_table(
                [
                    "scene",
                    "bodies",
                    "structure",
                    "joints",
                    "conf. of the true type",
                    "min chosen conf",
                    "RT px",
                    "seg s",
                    "s/m s",
                    "kin s",
                    "sdf s",
                ],
                rows,
            )
        )
        print(f"structures correct: {sum(r['structure'] for r in rs.values())}/{len(rs)}")
        print(f"joints of the right type: {sum(j['right'] for j in joints)}/{len(joints)}")
        print(
            "axis orientation error, deg: median "
            + _median([j.get("orient_deg", np.nan) for j in joints])
        )
        print(
            "revolute axis position error, mm: median "
            + _median([j.get("pos_mm", np.nan) for j in joints])
        )
        print(
            "joint range error (deg / mm): median "
            + _median([j.get("range_err", np.nan) for j in joints])
        )
        print(
            "round-trip RMS, px: median " + _median([r.get("rms_px", np.nan) for r in rs.values()])
        )
    print("\n(times on a shared, loaded 2-core machine: rough)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
