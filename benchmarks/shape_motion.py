"""Benchmark of 3-D shape and motion per body (thesis ch. 8) in both modes.

Synthetic articulated scenes (perception.synthetic) seen by the default camera
for 300 frames, with pixel noise, depth noise, bad tracks (jump, drift, swap) and
lost tracks. Each body is estimated from the features the generator sampled on
it, bad ones included (as if the segmentation had kept them). Printed per body
and mode:

* ``feat``/``kept``: features given / kept by the estimator;
* ``rot``: rotation error of the per-frame motion, degrees (mean / max);
* ``ctr``: error of the moved body centre, mm (mean / max); monocular after the
  least-squares scale of the trajectories (the camera frame fixes the rest);
* ``shape``: mean error of the first-frame structure of the good features, mm;
  rgbd as is, monocular after a similarity alignment (``scale`` is its factor);
* ``time``: seconds for the body.

Timings are taken on a machine shared with other jobs: read them as rough.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from perception import synthetic
from perception.registration import kabsch_similarity
from perception.rgbd import estimate_rgbd_motion
from perception.sfm import estimate_monocular_motion

SCENES = ("door", "drawer", "laptop")


def _make(name: str, seed: int, num_frames: int, args) -> synthetic.SyntheticSequence:
    rng = np.random.default_rng(seed)
    if name == "door":
        scene = synthetic.door_scene(rng, features_per_body=200)
    elif name == "drawer":
        scene = synthetic.drawer_scene(rng, features_per_body=200)
    else:
        scene = synthetic.laptop_scene(rng, features_per_body=150, background_features=150)
    motion = synthetic.random_motion(
        scene,
        rng,
        num_frames=num_frames,
        revolute_amplitude=(0.4, 0.7),
        prismatic_amplitude=(0.06, 0.1),
    )
    return synthetic.generate(
        scene,
        motion,
        synthetic.default_camera(),
        rng,
        noise_px=args.noise_px,
        depth_noise_m=args.depth_noise_m,
        bad_fraction=args.bad_fraction,
        lost_fraction=args.lost_fraction,
    )


def _errors(seq, b, motion, metric: bool):
    truth = seq.body_poses_C[b] @ np.linalg.inv(seq.body_poses_C[b, 0])
    have = np.all(np.isfinite(motion.poses), axis=(1, 2))
    R_err = motion.poses[have, :3, :3] @ np.swapaxes(truth[have, :3, :3], 1, 2)
    deg = np.degrees(Rotation.from_matrix(R_err).magnitude())
    rows = motion.feature_rows
    good = seq.bad_kind[rows] == 0
    P_true = seq.points_C[rows[good], 0]
    P_est = motion.points[good]
    c_est = P_est.mean(axis=0)
    c_true = P_true.mean(axis=0)
    moved_est = motion.poses[have, :3, :3] @ c_est + motion.poses[have, :3, 3]
    moved_true = truth[have, :3, :3] @ c_true + truth[have, :3, 3]
    if metric:
        s_shape = 1.0
        shape = np.linalg.norm(P_est - P_true, axis=1)
        s_traj = 1.0
    else:
        s_shape, R, t = kabsch_similarity(P_est, P_true)
        shape = np.linalg.norm(s_shape * P_est @ R.T + t - P_true, axis=1)
        s_traj = float(np.sum(moved_est * moved_true) / np.sum(moved_est * moved_est))
    ctr = 1000 * np.linalg.norm(s_traj * moved_est - moved_true, axis=1)
    return deg, ctr, 1000 * shape.mean(), s_shape, int(np.sum(~have))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--noise-px", type=float, default=0.5)
    parser.add_argument("--depth-noise-m", type=float, default=0.002)
    parser.add_argument("--bad-fraction", type=float, default=0.1)
    parser.add_argument("--lost-fraction", type=float, default=0.1)
    parser.add_argument("--modes", nargs="+", default=["rgbd", "monocular"])
    args = parser.parse_args()
    print(
        f"{args.frames} frames, noise {args.noise_px} px, depth noise {args.depth_noise_m} m, "
        f"bad {args.bad_fraction:.0%}, lost {args.lost_fraction:.0%} (timings on a shared machine)"
    )
    header = (
        f"{'scene':<8}{'seed':>4} {'body':<11}{'mode':<10}{'feat':>5}{'kept':>5} "
        f"{'rot mean/max deg':>17} {'ctr mean/max mm':>16} {'shape mm':>9} {'scale':>6} "
        f"{'noPose':>6} {'time s':>7}  status"
    )
    print(header)
    print("-" * len(header))
    for name in args.scenes:
        for seed in args.seeds:
            seq = _make(name, seed, args.frames, args)
            tracks = seq.tracks
            for b in range(seq.num_bodies):
                rows = np.flatnonzero(seq.source_body == b)
                for mode in args.modes:
                    t0 = time.perf_counter()
                    if mode == "rgbd":
                        motion = estimate_rgbd_motion(
                            tracks.xyz[rows],
                            tracks.valid[rows],
                            body=b,
                            feature_rows=rows,
                            rng=np.random.default_rng(seed),
                        )
                    else:
                        motion, _ = estimate_monocular_motion(
                            tracks.uv[rows],
                            tracks.valid[rows],
                            tracks.t,
                            tracks.K,
                            body=b,
                            feature_rows=rows,
                        )
                    dt = time.perf_counter() - t0
                    prefix = (
                        f"{name:<8}{seed:>4} {seq.body_names[b]:<11}{mode:<10}{len(rows):>5}"
                        f"{len(motion.feature_rows) if motion.ok else 0:>5} "
                    )
                    if not motion.ok:
                        print(
                            prefix + f"{'-':>17} {'-':>16} {'-':>9} {'-':>6} {'-':>6} "
                            f"{dt:>7.2f}  {motion.message[:70]}"
                        )
                        continue
                    deg, ctr, shape, scale, missing = _errors(seq, b, motion, mode == "rgbd")
                    rot = f"{deg.mean():>8.3f}/{deg.max():<8.3f}"
                    centre = f"{ctr.mean():>7.2f}/{ctr.max():<8.2f}"
                    print(
                        prefix
                        + f"{rot} {centre} {shape:>9.2f} {scale:>6.3f} {missing:>6} {dt:>7.2f}  ok"
                    )


if __name__ == "__main__":
    main()
