"""Benchmark of the LK tracker against the simulator's truth, on the frames of real pushes.

For each case ``OBJECT:SEED:PUSH`` it runs ``ipm explore``'s loop (rgbd, 640x480 at 30 Hz,
the seeded random planner) up to push ``PUSH`` and records that interaction's camera frames
(color, the arm mask the tracker is given, depth, the label image) and every body's pose at
every simulation step (cached under ``out/tracking_frames/``). Then it tracks each window of
the interaction (the approach, and the push from the restart on) again with every tracker
setting asked for, and scores each feature against the truth:

- the feature's body is the label under its first position; its first 3-D point (from
  depth) is carried by that body's true motion to each later frame and projected into the
  image (the image at time t shows the scene of t or one frame before: the lag that fits
  best is used);
- a feature is **bad** when its tracked position leaves the projection by more than 3 px in
  some frame where it is valid. Bad features on a body the truth holds still are what
  made spurious moving bodies (refrigerator seed 0, push 3).

Prints one row per case, window and setting: features, features on bodies that moved
(> 5 mm), bad features and their share, median error.

    .venv/bin/python benchmarks/tracking.py --cases refrigerator:0:3,refrigerator:0:4 \\
        --margins 0,12

Never passes or fails; the recording costs one explore run per case (minutes).
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import format_table  # noqa: E402

CACHE = Path("out/tracking_frames")
CACHE_VERSION = 1


def record(obj: str, seed: int, push: int) -> dict:
    """Runs the explore loop to push ``push`` (1-based) and records its frames and poses."""
    from pydrake.multibody.tree import BodyIndex
    from pydrake.systems.framework import EventStatus

    import perception.tracking as tracking
    from diagrams.explore import explore_setup
    from diagrams.interactive_perception import build_interactive_perception

    _, scenario, config = explore_setup(
        obj,
        mode="rgbd",
        pushes=10,
        stable=3,
        seed=seed,
        width=640,
        height=480,
        fps=30,
        max_features=500,
        distance=0.05,
    )
    ip = build_interactive_perception(scenario, config=config)
    station, plant = ip.station, ip.station.plant
    plant_context = plant.GetMyContextFromRoot(ip.context)
    station_context = station.diagram.GetMyContextFromRoot(ip.context)
    label_port = station.diagram.GetOutputPort(f"{station.camera.name}.label_image")
    bodies = [BodyIndex(i) for i in range(plant.num_bodies())]
    frames, poses, on = [], [], [False]
    core_start, core_step = tracking.FeatureTrackerCore.start, tracking.FeatureTrackerCore.step

    def keep(kind, image, mask, depth, t):
        if on[0]:
            labels = np.asarray(label_port.Eval(station_context).data)[:, :, 0].copy()
            copy = [None if a is None else np.array(a) for a in (image, mask, depth)]
            frames.append((kind, *copy, float(t), labels))

    def start(self, image, *, t=0.0, mask=None, depth=None):
        keep("start", image, mask, depth, t)
        return core_start(self, image, t=t, mask=mask, depth=depth)

    def step(self, image, t, *, mask=None, depth=None):
        keep("step", image, mask, depth, t)
        return core_step(self, image, t, mask=mask, depth=depth)

    def monitor(root):
        if on[0]:
            body_poses = [
                plant.EvalBodyPoseInWorld(plant_context, plant.get_body(b)) for b in bodies
            ]
            poses.append((root.get_time(), np.stack([X.GetAsMatrix4() for X in body_poses])))
        return EventStatus.DidNothing()

    tracking.FeatureTrackerCore.start, tracking.FeatureTrackerCore.step = start, step
    try:
        ip.simulator.set_monitor(monitor)
        log = []
        for k in range(push):
            command = ip.plan_next()
            on[0] = k == push - 1
            rec = ip.run_interaction(command)
            log.append(f"push {k + 1}: {command.action} on link {command.link}: {rec.phase}")
    finally:
        tracking.FeatureTrackerCore.start, tracking.FeatureTrackerCore.step = core_start, core_step
        on[0] = False
    return {
        "version": CACHE_VERSION,
        "frames": frames,
        "pose_t": np.array([p[0] for p in poses]),
        "poses": np.stack([p[1] for p in poses]) if poses else np.zeros((0, len(bodies), 4, 4)),
        "K": np.asarray(station.camera.K),
        "X_WC": np.asarray(station.camera.X_WC),
        "tracker": config.tracker,
        "body_names": [plant.get_body(b).name() for b in bodies],
        "log": log,
    }


def load_or_record(obj: str, seed: int, push: int) -> dict:
    path = CACHE / f"{obj}_s{seed}_p{push}.pkl"
    if path.is_file():
        data = pickle.loads(path.read_bytes())
        if data.get("version") == CACHE_VERSION:
            return data
    data = record(obj, seed, push)
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(pickle.dumps(data))
    tmp.replace(path)
    return data


def windows(frames) -> list[list]:
    """The interaction's tracking windows: each starts where the tracker restarted."""
    out = []
    for f in frames:
        if f[0] == "start" or not out:
            out.append([])
        out[-1].append(f)
    return out


def score(data: dict, window, config, lag: int):
    """Tracks ``window`` with ``config``; returns (tracks, body per feature, max error px,
    max true 3-D motion m)."""
    from perception.tracking import FeatureTrackerCore

    K, X_WC = data["K"], data["X_WC"]
    X_CW = np.linalg.inv(X_WC)
    dt = 1.0 / 30.0

    def pose(t):
        return data["poses"][int(np.argmin(np.abs(data["pose_t"] - t)))]

    core = FeatureTrackerCore(K, config=config, X_WC=X_WC)
    _, image, mask, depth, t, labels = window[0]
    core.start(image, t=t, mask=mask, depth=depth)
    for _, image, mask, depth, t, _ in window[1:]:
        core.step(image, t, mask=mask, depth=depth)
    tr = core.tracks()
    n = tr.num_features
    ij = np.clip(np.rint(tr.uv[:, 0]).astype(int), 0, [labels.shape[1] - 1, labels.shape[0] - 1])
    body = labels[ij[:, 1], ij[:, 0]].astype(int)
    p0 = tr.xyz[:, 0] @ X_WC[:3, :3].T + X_WC[:3, 3]
    P0 = pose(tr.t[0] - lag * dt)
    err, motion = np.zeros(n), np.zeros(n)
    for j in range(1, tr.num_frames):
        Pj = pose(tr.t[j] - lag * dt)
        for b in np.unique(body):
            rows = np.flatnonzero((body == b) & tr.valid[:, j] & np.isfinite(p0).all(axis=1))
            T = Pj[b] @ np.linalg.inv(P0[b]) if 0 <= b < len(Pj) else np.eye(4)
            pw = p0[rows] @ T[:3, :3].T + T[:3, 3]
            pc = pw @ X_CW[:3, :3].T + X_CW[:3, 3]
            uv = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
            err[rows] = np.fmax(err[rows], np.linalg.norm(tr.uv[rows, j] - uv, axis=1))
            motion[rows] = np.fmax(motion[rows], np.linalg.norm(pw - p0[rows], axis=1))
    return tr, body, err, motion


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--cases",
        default="refrigerator:0:3,refrigerator:0:4,office_door:0:1",
        help="comma-separated OBJECT:SEED:PUSH (PUSH counts from 1)",
    )
    parser.add_argument(
        "--margins", default="0,12", help="comma-separated detect_margin_px values to compare"
    )
    args = parser.parse_args(argv)
    cases = []
    for item in args.cases.split(","):
        parts = item.split(":")
        if len(parts) != 3 or not parts[1].isdigit() or not parts[2].isdigit() or parts[2] == "0":
            parser.error(f"--cases: expected OBJECT:SEED:PUSH with PUSH >= 1, got {item!r}")
        cases.append((parts[0], int(parts[1]), int(parts[2])))
    try:
        margins = [int(m) for m in args.margins.split(",")]
    except ValueError:
        parser.error(f"--margins: expected comma-separated integers, got {args.margins!r}")
    start = time.perf_counter()
    rows = []
    for obj, seed, push in cases:
        data = load_or_record(obj, seed, push)
        print(f"{obj} seed {seed}: " + "; ".join(data["log"]), flush=True)
        for w, window in enumerate(windows(data["frames"])):
            name = "approach" if w == 0 and len(windows(data["frames"])) > 1 else "push"
            for margin in margins:
                config = dataclasses.replace(data["tracker"], detect_margin_px=margin)
                best = None
                for lag in (0, 1):
                    tr, body, err, motion = score(data, window, config, lag)
                    key = float(np.median(err)) + float(np.mean(err > 3.0))
                    if best is None or key < best[0]:
                        best = (key, tr, body, err, motion)
                _, tr, body, err, motion = best
                bad = err > 3.0
                moving = motion > 0.005
                rows.append(
                    [
                        f"{obj} s{seed} p{push}",
                        name,
                        margin,
                        tr.num_features,
                        int(moving.sum()),
                        int(bad.sum()),
                        f"{100 * bad.mean():.1f}" if len(bad) else "-",
                        int((bad & ~moving).sum()),
                        f"{np.median(err):.2f}" if len(err) else "-",
                    ]
                )
    print()
    print(
        format_table(
            [
                "case",
                "window",
                "margin px",
                "features",
                "on moving bodies",
                "bad (> 3 px)",
                "bad %",
                "bad on still bodies",
                "median err px",
            ],
            rows,
            title="LK tracks against the simulator's truth",
        )
    )
    print(f"\n{len(cases)} case(s), {(time.perf_counter() - start) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
