"""Benchmark of the planar skill (thesis ch. 6) on synthetic planar objects.

For each planar synthetic object (a scissors-like revolute pair, a prismatic
pair, and the chains "PRPRPRP", "RPRPRPR", "RRRRRRRR", "RRPRPRRPR" of thesis
ch. 11), runs ``--trials`` trials with different seeds (a new random pose,
shape sample and random joint motion each), with pixel noise, bad features
(jumping, drifting, swapped) and lost features, seen by an overhead 640x480
camera, and prints a table: structure found (x/trials), joints right, mean
revolute point error, mean prismatic axis error, the trials in which the
analysis raised (counted as not found, the error printed), and the analysis time.

Timings are wall-clock on whatever machine runs this (shared CPUs distort them).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from perception import synthetic as syn
from perception.planar import analyze_planar

OBJECTS = ("scissors", "prismatic", "PRPRPRP", "RPRPRPR", "RRRRRRRR", "RRPRPRRPR")


def make_sequence(
    name: str,
    seed: int,
    *,
    bad_fraction: float,
    lost_fraction: float,
    num_frames: int,
    noise_px: float,
    background_features: int,
) -> syn.SyntheticSequence:
    """One synthetic trial of object ``name`` (deterministic for a seed)."""
    rng = np.random.default_rng(seed)
    if name == "scissors":
        scene = syn.scissors_scene(rng, background_features=background_features)
    elif name == "prismatic":
        scene = syn.prismatic_pair_scene(rng, background_features=background_features)
    else:
        scene = syn.planar_chain_scene(name, rng, background_features=background_features)
    motion = syn.random_motion(scene, rng, num_frames=num_frames)
    camera = syn.top_down_camera(height_m=1.0)
    return syn.generate(
        scene,
        motion,
        camera,
        rng,
        noise_px=noise_px,
        bad_fraction=bad_fraction,
        lost_fraction=lost_fraction,
    )


def run(args: argparse.Namespace) -> list[dict]:
    """Runs the trials and returns one row of results per object."""
    rows = []
    for name in args.objects:
        k = OBJECTS.index(name)  # Seeds depend on the object, not on its place in the list.
        ok = right = expected = extra = errors = 0
        point_err: list[float] = []
        axis_err: list[float] = []
        times: list[float] = []
        features: list[int] = []
        for trial in range(args.trials):
            seq = make_sequence(
                name,
                args.seed + 1000 * k + trial,
                bad_fraction=args.bad,
                lost_fraction=args.lost,
                num_frames=args.frames,
                noise_px=args.noise,
                background_features=args.background,
            )
            start = time.perf_counter()
            features.append(seq.tracks.num_features)
            try:
                result = analyze_planar(seq.tracks)
            except Exception as e:  # noqa: BLE001 (a crash is counted and reported)
                times.append(time.perf_counter() - start)
                errors += 1
                print(f"  {name} seed {args.seed + 1000 * k + trial}: {type(e).__name__}: {e}")
                continue
            times.append(time.perf_counter() - start)
            match = syn.match_planar_structure(seq, result.segmentation, result.model)
            ok += match.structure_ok
            right += match.joints_right
            expected += match.joints_expected
            extra += match.extra_joints
            point_err.extend(match.point_errors_px)
            axis_err.extend(match.axis_errors_deg)
        rows.append(
            dict(
                name=name,
                features=float(np.mean(features)),
                ok=ok,
                right=right,
                expected=expected,
                extra=extra,
                errors=errors,
                point=float(np.mean(point_err)) if point_err else float("nan"),
                axis=float(np.mean(axis_err)) if axis_err else float("nan"),
                mean_s=float(np.mean(times)),
                max_s=float(np.max(times)),
            )
        )
        print_row(rows[-1], args.trials)
    return rows


def print_header(args: argparse.Namespace) -> None:
    print(
        f"planar skill: {args.trials} trials per object, {args.frames} frames, "
        f"noise {args.noise} px, bad {args.bad:.0%}, lost {args.lost:.0%}, "
        f"{args.background} background features"
    )
    print(
        f"{'object':<11} {'features':>8} {'structure':>9} {'joints right':>12} "
        f"{'extra':>5} {'errors':>6} {'rev pt err px':>13} {'pri axis deg':>12} "
        f"{'mean s':>7} {'max s':>6}"
    )


def print_row(r: dict, trials: int) -> None:
    print(
        f"{r['name']:<11} {r['features']:>8.0f} {r['ok']:>6}/{trials:<2} "
        f"{r['right']:>8}/{r['expected']:<3} {r['extra']:>5} {r['errors']:>6} {r['point']:>13.2f} "
        f"{r['axis']:>12.2f} {r['mean_s']:>7.2f} {r['max_s']:>6.2f}",
        flush=True,
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=30, help="trials per object")
    parser.add_argument("--frames", type=int, default=60, help="frames per trial")
    parser.add_argument("--noise", type=float, default=0.5, help="pixel noise sigma, px")
    parser.add_argument("--bad", type=float, default=0.1, help="fraction of bad features")
    parser.add_argument("--lost", type=float, default=0.2, help="fraction of lost features")
    parser.add_argument("--background", type=int, default=100, help="background features")
    parser.add_argument("--seed", type=int, default=0, help="base seed")
    parser.add_argument("--objects", nargs="+", default=list(OBJECTS), choices=OBJECTS)
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error("--trials must be >= 1")
    print_header(args)
    run(args)


if __name__ == "__main__":
    main()
