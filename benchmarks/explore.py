"""Benchmark of interactive perception: per-stage times and structure correctness.

Three tables:

1. **Analysis time** of one interaction (the analysis diagram: segmentation, shape and
   motion, kinematic structure, SDF) on synthetic tracks of the thesis's 3-D scenes at
   the thesis's size (default 500 features x 300 frames, rgbd). Goal: <= 10 s.
2. The same on the **recorded** scripted pushes of catalog scenes (the real rendered
   640x480 tracks cached in ``out/recordings/``; ``--recordings``, skipped for a scene
   whose recording is not cached: recording one takes minutes), with the structure
   found against the ground truth.
3. **Explore** runs (the full system: simulated pushes chosen by the baseline planner) on
   catalog objects: pushes used, stop reason, per-stage wall times, and, against the
   ground truth, whether each true joint was found with the right type and its axis error.

Prints tables; never passes or fails on time. Times depend on the machine's load.

    .venv/bin/python benchmarks/explore.py --objects laptop,drawers --pushes 10
    .venv/bin/python benchmarks/explore.py --skip-explore          # tables 1 and 2 only
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from diagrams.interactive_perception import (
    ExploreConfig,
    StageTimes,
    build_analysis_diagram,
    build_interactive_perception,
)
from diagrams.report import ground_truth_body_names, ground_truth_errors, unmoved_free_bodies
from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
from perception import synthetic
from perception.tracking import TrackerConfig


def _table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def analysis_table(scenes, *, features: int, frames: int, seed: int) -> str:
    rows = [
        [
            "scene",
            "N",
            "T",
            "seg [s]",
            "shape [s]",
            "kin [s]",
            "sdf [s]",
            "total [s]",
            "joints found",
        ]
    ]
    for name in scenes:
        rng = np.random.default_rng(seed)
        scene = getattr(synthetic, f"{name}_scene")(rng, features_per_body=features // 2)
        motion = synthetic.random_motion(scene, rng, num_frames=frames)
        cam = synthetic.default_camera()
        seq = synthetic.generate(
            scene, motion, cam, rng, noise_px=0.5, depth_noise_m=0.001, bad_fraction=0.05
        )
        tracks = dataclasses.replace(seq.tracks, X_WC=cam.X_WC)
        analysis = build_analysis_diagram(config=ExploreConfig(seed=seed))
        times = StageTimes()
        _, motions = analysis.analyze(tracks, times)
        model, _, _ = analysis.accumulate(motions, times)
        found = ",".join(j.type[0].upper() for j in model.joints if j.type != "rigid") or "-"
        truth = ",".join(j.type[0].upper() for j in seq.joints)
        rows.append(
            [
                name,
                str(tracks.num_features),
                str(tracks.num_frames),
                f"{times.segmentation:.2f}",
                f"{times.shape_motion:.2f}",
                f"{times.kinematics:.2f}",
                f"{times.model:.2f}",
                f"{times.analysis:.2f}",
                f"{found} (true {truth})",
            ]
        )
        print(_table(rows), flush=True) if name == scenes[-1] else None
    return _table(rows)


def recordings_table(names, *, cache_dir: str, seed: int, mode: str) -> str:
    """Analysis stage times and structure on cached recordings (see the module docstring)."""
    from pathlib import Path

    from diagrams.recording import Recording

    rows = [["scene", "N", "T", "seg [s]", "shape [s]", "kin [s]", "total [s]", "joints found"]]
    for name in names:
        path = Path(cache_dir) / f"{name}_640x480.npz"
        if not path.is_file():
            print(f"  {name}: no cached recording at {path}, skipped", flush=True)
            continue
        rec = Recording.load(path)
        analysis = build_analysis_diagram(config=ExploreConfig(seed=seed, mode=mode))
        times = StageTimes()
        _, motions = analysis.analyze(rec.tracks, times)
        model, _, _ = analysis.accumulate(motions, times)
        found = ",".join(j.type[0].upper() for j in model.joints if j.type != "rigid") or "-"
        truth = ",".join(j.type[0].upper() for j in rec.truth.joints if j.type not in ("rigid",))
        rows.append(
            [
                name,
                str(rec.tracks.num_features),
                str(rec.tracks.num_frames),
                f"{times.segmentation:.2f}",
                f"{times.shape_motion:.2f}",
                f"{times.kinematics:.2f}",
                f"{times.analysis:.2f}",
                f"{found} (true {truth})",
            ]
        )
        print(_table(rows), flush=True)
    return _table(rows)


def explore_row(name: str, args) -> list[str]:
    scenario = Scenario(
        objects=[ObjectPlacement(name=name)],
        camera=CameraConfig(width=args.width, height=args.height, fps=args.fps),
    )
    config = ExploreConfig(
        mode=args.mode,
        max_pushes=args.pushes,
        seed=args.seed,
        tracker=TrackerConfig(max_features=args.max_features),
    )
    wall0 = time.perf_counter()
    ip = build_interactive_perception(scenario, config=config)
    key = next(iter(ip.station.objects))
    obj, instances = ip.station.objects[key]
    truth = obj.ground_truth(
        ip.station.plant, ip.station.plant.GetMyContextFromRoot(ip.context), instances
    )

    truths = [truth]  # after each interaction too: which free bases a push moved

    def progress(rec) -> None:
        truths.append(
            obj.ground_truth(
                ip.station.plant, ip.station.plant.GetMyContextFromRoot(ip.context), instances
            )
        )
        c = rec.command
        print(
            f"  {name} #{rec.index + 1}: {c.action if c else '-'} on link "
            f"{c.link if c else '-'}: {rec.phase}; {rec.tracks.num_features} features, "
            f"{len(set(rec.labels[rec.labels >= 0].tolist()))} bodies; joints "
            f"{[(j.parent, j.child, j.type) for j in rec.model.joints]}; "
            f"analysis {rec.times.analysis:.1f} s",
            flush=True,
        )

    ip.run(on_interaction=progress)
    wall = time.perf_counter() - wall0
    gt = ground_truth_errors(
        ip.model,
        ground_truth_body_names(ip.records, truth),
        truth,
        unmoved=unmoved_free_bodies(truths),
    )
    totals = StageTimes()
    for r in ip.records:
        for f in dataclasses.fields(StageTimes):
            setattr(totals, f.name, getattr(totals, f.name) + getattr(r.times, f.name))
    joints = "; ".join(
        f"{e['name']}:{e['type'][0].upper()}->"
        + (e["discovered_type"][0].upper() if e["discovered_type"] else "-")
        + (f" {e['axis_error_deg']:.1f}deg" if e["axis_error_deg"] is not None else "")
        for e in gt["joints"]
    )
    worst = max((r.times.analysis for r in ip.records), default=0.0)
    return [
        name,
        str(len(ip.records)),
        ip.stop_reason[:28],
        f"{totals.simulate:.0f}",
        f"{totals.analysis:.1f}",
        f"{worst:.1f}",
        f"{wall:.0f}",
        "yes" if gt["structure_correct"] else "no",
        joints,
    ]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="door,drawer,laptop", help="synthetic scenes")
    parser.add_argument("--features", type=int, default=500)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument(
        "--recordings", default="laptop,drawers,scissors", help="cached recorded scenes"
    )
    parser.add_argument("--recordings-dir", default="out/recordings")
    parser.add_argument("--objects", default="laptop,drawers,scissors")
    parser.add_argument("--pushes", type=int, default=10)
    parser.add_argument("--mode", default="rgbd", choices=("rgbd", "monocular"))
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--max-features", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-analysis", action="store_true")
    parser.add_argument("--skip-recordings", action="store_true")
    parser.add_argument("--skip-explore", action="store_true")
    args = parser.parse_args(argv)
    if not args.skip_analysis:
        print(
            f"Analysis of one interaction ({args.features} features x {args.frames} frames, "
            "rgbd, synthetic tracks):",
            flush=True,
        )
        analysis_table(
            [s.strip() for s in args.scenes.split(",") if s.strip()],
            features=args.features,
            frames=args.frames,
            seed=args.seed,
        )
    if not args.skip_recordings:
        print(
            "\nAnalysis of one recorded scripted interaction (640x480, "
            f"{args.mode}, out/recordings):",
            flush=True,
        )
        recordings_table(
            [s.strip() for s in args.recordings.split(",") if s.strip()],
            cache_dir=args.recordings_dir,
            seed=args.seed,
            mode=args.mode,
        )
    if not args.skip_explore:
        print(
            f"\nExplore ({args.mode}, camera {args.width}x{args.height} at {args.fps:g} Hz, "
            f"at most {args.pushes} pushes, seed {args.seed}):",
            flush=True,
        )
        rows = [
            [
                "object",
                "pushes",
                "stop",
                "sim wall [s]",
                "analysis [s]",
                "worst analysis [s]",
                "total [s]",
                "structure",
                "joints (true->found)",
            ]
        ]
        for name in [o.strip() for o in args.objects.split(",") if o.strip()]:
            rows.append(explore_row(name, args))
            print(_table(rows), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
