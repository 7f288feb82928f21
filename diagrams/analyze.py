"""ipm analyze: the interactive-perception analysis on recorded tracks or a real video.

For users with their own robot or videos: the same perception chain as ``ipm explore``
(segmentation, shape and motion, kinematic structure, SDFormat model) on data recorded
elsewhere, in the **camera frame** (there is no world here).

``ipm analyze --tracks FILE.npz [--mode rgbd|monocular] --out DIR`` reads feature tracks
in this format (numpy ``.npz``):

======================  =========================  ==========================================
key                     shape, dtype               meaning
======================  =========================  ==========================================
``uv``                  (N, T, 2) float            pixels (u right, v down); NaN when lost
``K``                   (3, 3) float               pinhole intrinsics, fx, fy > 0
``image_size``          (2,) int                   (width, height), pixels
``xyz`` (optional)      (N, T, 3) float            metres, camera frame (+z forward); NaN
                                                   unknown. Needed for ``--mode rgbd``
``colors`` (optional)   (N, 3) uint8               RGB color of each feature
``image`` (optional)    (H, W, 3) uint8            RGB first frame (for the overlays)
``t`` (optional)        (T,) float                 strictly increasing times, s
                                                   (default 30 frames per second)
======================  =========================  ==========================================

``--mode`` defaults to ``rgbd`` when ``xyz`` is there, else ``monocular``.

``ipm analyze --video FILE [--depth DEPTH.npy] --fx .. --fy .. --cx .. --cy .. --out DIR``
tracks LK features in a video with OpenCV (:class:`perception.tracking.FeatureTrackerCore`,
at most ``--max-frames`` frames), saves them as ``DIR/tracks.npz`` in the format above (so
``--tracks DIR/tracks.npz`` repeats the analysis) and analyses them. ``--depth`` is a
``.npy`` array (T, H, W) of depth in metres aligned with the video frames (0 or NaN:
unknown); with it the mode is ``rgbd``.

Writes ``report.json`` (:mod:`diagrams.report`, ``frame: camera``), ``model.sdf`` (+ hull
meshes) when a model was found, and the overlays ``interaction_01_before.png``/
``_after.png`` when the first image is known. Bad input (missing keys, wrong shapes or
dtypes, a video that cannot be opened or has fewer than 2 frames, missing or non-positive
intrinsics, an output folder that cannot be written) is one line on stderr and exit code
2, with nothing left in ``DIR``.
"""

from __future__ import annotations

import argparse
import time
import zipfile
from pathlib import Path

import numpy as np

from perception.evidence import FeatureTracks

__all__ = [
    "add_arguments",
    "analyze_tracks",
    "load_tracks_npz",
    "read_video",
    "run",
    "save_tracks_npz",
]

_DEFAULT_FPS = 30.0


def _array(data, key: str, path, *, ndim: int, last: int | None, kinds: str) -> np.ndarray:
    a = data[key]
    if a.dtype.kind not in kinds:
        raise ValueError(f"{path}: key {key!r}: expected a numeric array, got dtype {a.dtype}")
    if a.ndim != ndim or (last is not None and a.shape[-1] != last):
        want = {2: "(N, 3)", 3: f"(N, T, {last})"}.get(ndim, f"{ndim}-D")
        raise ValueError(f"{path}: key {key!r}: expected shape {want}, got {a.shape}")
    return a


def load_tracks_npz(path: str | Path) -> FeatureTracks:
    """Reads feature tracks in the documented npz format.

    Raises:
        ValueError: the file is not a readable npz, a required key is missing, or a key
            has the wrong shape, dtype or values (the message names the key).
        OSError: the file cannot be read.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--tracks: {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (ValueError, zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"--tracks: {path} is not a readable .npz file ({e})") from e
    for key in ("uv", "K", "image_size"):
        if key not in data:
            raise ValueError(f"{path}: missing key {key!r} (has {sorted(data)})")
    uv = _array(data, "uv", path, ndim=3, last=2, kinds="fiu").astype(float)
    n, t = uv.shape[:2]
    if n == 0 or t < 2:
        raise ValueError(
            f"{path}: key 'uv': expected N >= 1 features and T >= 2 frames, got {uv.shape}"
        )
    K = data["K"]
    if K.dtype.kind not in "fiu" or K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"{path}: key 'K': expected a finite (3, 3) matrix, got {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(
            f"{path}: key 'K': focal lengths must be positive, got {K[0, 0]}, {K[1, 1]}"
        )
    size = data["image_size"]
    if size.dtype.kind not in "iu" or size.shape != (2,) or np.any(size <= 0):
        raise ValueError(
            f"{path}: key 'image_size': expected 2 positive integers (width, height), got {size!r}"
        )
    width, height = int(size[0]), int(size[1])
    xyz = None
    if "xyz" in data:
        xyz = _array(data, "xyz", path, ndim=3, last=3, kinds="fiu").astype(float)
        if xyz.shape[:2] != (n, t):
            raise ValueError(f"{path}: key 'xyz': expected shape ({n}, {t}, 3), got {xyz.shape}")
    image = None
    if "image" in data:
        image = data["image"]
        if image.dtype != np.uint8 or image.shape != (height, width, 3):
            raise ValueError(
                f"{path}: key 'image': expected uint8 ({height}, {width}, 3), got "
                f"{image.dtype} {image.shape}"
            )
    if "colors" in data:
        colors = data["colors"]
        if colors.dtype != np.uint8 or colors.shape != (n, 3):
            raise ValueError(
                f"{path}: key 'colors': expected uint8 ({n}, 3), got {colors.dtype} {colors.shape}"
            )
    else:
        colors = np.zeros((n, 3), np.uint8)
    if "t" in data:
        ts = data["t"]
        if ts.dtype.kind not in "fiu" or ts.shape != (t,):
            raise ValueError(f"{path}: key 't': expected shape ({t},), got {ts.shape}")
        ts = ts.astype(float)
        if not np.all(np.isfinite(ts)) or np.any(np.diff(ts) <= 0):
            raise ValueError(f"{path}: key 't': expected finite, strictly increasing times")
    else:
        ts = np.arange(t) / _DEFAULT_FPS
    if np.any(np.isinf(uv)) or (xyz is not None and np.any(np.isinf(xyz))):
        raise ValueError(f"{path}: keys 'uv'/'xyz': use NaN, not infinity, for lost features")
    valid = np.all(np.isfinite(uv), axis=2)
    try:
        return FeatureTracks(
            ids=np.arange(n),
            uv=np.where(valid[:, :, None], uv, np.nan),
            valid=valid,
            colors=colors,
            t=ts,
            K=K.astype(float),
            image_size=(width, height),
            xyz=xyz,
            first_image=image,
        )
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from e


def save_tracks_npz(path: str | Path, tracks: FeatureTracks) -> Path:
    """Writes ``tracks`` in the documented npz format (what :func:`load_tracks_npz` reads).

    Raises:
        OSError: the file cannot be written.
    """
    path = Path(path)
    uv = np.where(tracks.valid[:, :, None], tracks.uv, np.nan)
    first = np.argmax(tracks.valid, axis=1) if tracks.num_frames else np.zeros(0, int)
    data = {
        "uv": uv,
        "K": np.asarray(tracks.K, float),
        "image_size": np.asarray(tracks.image_size, np.int64),
        "t": np.asarray(tracks.t, float),
        "colors": np.asarray(tracks.colors)[np.arange(tracks.num_features), first].astype(np.uint8),
    }
    if tracks.xyz is not None:
        data["xyz"] = np.where(tracks.valid[:, :, None], tracks.xyz, np.nan)
    if tracks.first_image is not None:
        data["image"] = np.asarray(tracks.first_image, np.uint8)
    with open(path, "wb") as f:
        np.savez_compressed(f, **data)
    return path


def read_video(
    path: str | Path,
    K: np.ndarray,
    *,
    depth_path: str | Path | None = None,
    max_frames: int = 300,
    max_features: int = 500,
) -> FeatureTracks:
    """Tracks LK features through a video file.

    Args:
        path: a video OpenCV can read.
        K: (3, 3) intrinsics.
        depth_path: optional ``.npy`` (T, H, W) depth in metres, aligned with the frames.
        max_frames: frames read at most.
        max_features: features detected in the first frame.

    Returns:
        The tracks (``xyz`` when depth is given; ``first_image`` the first frame).

    Raises:
        ValueError: the video cannot be opened or has fewer than 2 frames; the depth
            file is unreadable or does not match the frames.
    """
    import cv2

    from perception.tracking import FeatureTrackerCore, TrackerConfig

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--video: {path} does not exist")
    depth = None
    if depth_path is not None:
        try:
            depth = np.load(depth_path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ValueError(f"--depth: cannot read {depth_path} as a .npy array ({e})") from e
        if depth.ndim != 3 or depth.dtype.kind != "f":
            raise ValueError(
                f"--depth: expected a float (T, H, W) array, got {depth.dtype} {depth.shape}"
            )
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"--video: OpenCV cannot open {path}")
    fps = cap.get(cv2.CAP_PROP_FPS)
    fps = fps if np.isfinite(fps) and fps > 0 else _DEFAULT_FPS
    core = FeatureTrackerCore(K, config=TrackerConfig(max_features=int(max_features)))
    frames = 0
    try:
        while frames < max_frames:
            ok, bgr = cap.read()
            if not ok or bgr is None:
                break
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            d = None
            if depth is not None:
                if frames >= depth.shape[0] or depth.shape[1:] != rgb.shape[:2]:
                    raise ValueError(
                        f"--depth: expected ({frames + 1}+, {rgb.shape[0]}, {rgb.shape[1]}) "
                        f"depth frames, got {depth.shape}"
                    )
                d = np.nan_to_num(depth[frames].astype(np.float32), nan=0.0)
            if frames == 0:
                first = rgb
                core.start(rgb, t=0.0, depth=d)
            else:
                core.step(rgb, frames / fps, depth=d)
            frames += 1
    finally:
        cap.release()
    if frames < 2:
        raise ValueError(f"--video: {path} has {frames} readable frame(s); at least 2 are needed")
    import dataclasses

    return dataclasses.replace(core.tracks(), first_image=first)


def analyze_tracks(tracks: FeatureTracks, *, mode: str, seed: int = 0):
    """Runs the perception chain (the analysis diagram) on one set of tracks.

    Returns:
        (kinematic_model, labels (N,) body per feature or -1, StageTimes, segmentation).
    """
    from diagrams.interactive_perception import ExploreConfig, StageTimes, build_analysis_diagram

    analysis = build_analysis_diagram(config=ExploreConfig(mode=mode, seed=seed))
    times = StageTimes()
    seg, motions = analysis.analyze(tracks, times)
    model, _, _ = analysis.accumulate(motions, times)
    rows = {int(f): r for r, f in enumerate(tracks.ids)}
    labels = np.full(tracks.num_features, -1, dtype=np.int64)
    for fid, lab in zip(seg.feature_ids, seg.labels, strict=True):
        if int(fid) in rows:
            labels[rows[int(fid)]] = int(lab)
    return model, labels, times, seg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the analyze options to ``parser``."""
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--tracks", help="feature tracks (.npz, format in the module docs)")
    src.add_argument("--video", help="a video file to track features in")
    parser.add_argument("--depth", help="with --video: depth frames (.npy, T x H x W, metres)")
    parser.add_argument("--mode", choices=("rgbd", "monocular"), default=None)
    for name in ("fx", "fy", "cx", "cy"):
        parser.add_argument(f"--{name}", type=float, default=None, help=f"with --video: {name}, px")
    parser.add_argument("--max-frames", type=int, default=300, help="with --video (default 300)")
    parser.add_argument("--max-features", type=int, default=500, help="with --video (default 500)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random choices")
    parser.add_argument("--out", required=True, help="output folder")


def _intrinsics(args) -> np.ndarray:
    values = {}
    for name in ("fx", "fy", "cx", "cy"):
        v = getattr(args, name)
        if v is None:
            raise ValueError(f"--{name}: required with --video (camera intrinsics, pixels)")
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"--{name}: expected a positive number of pixels, got {v}")
        values[name] = float(v)
    return np.array(
        [[values["fx"], 0.0, values["cx"]], [0.0, values["fy"], values["cy"]], [0.0, 0.0, 1.0]]
    )


def run(args: argparse.Namespace) -> int:
    """Runs ``ipm analyze``; returns 0 when a model was found, 1 when not.

    Raises:
        ValueError: bad input (see the module docstring); OSError: unwritable output.
    """
    from diagrams.explore import abort_out_dir, commit_out_dir, prepare_out_dir
    from diagrams.overlays import save_interaction_overlays
    from diagrams.report import build_report, confidence_table, features_to_json, write_report
    from perception.object_model import write_object_model

    wall0 = time.perf_counter()
    if int(args.seed) < 0:
        raise ValueError(f"--seed: expected >= 0, got {args.seed}")
    if args.tracks is not None:
        for name in ("depth", "fx", "fy", "cx", "cy"):
            if getattr(args, name) is not None:
                raise ValueError(f"--{name}: only with --video (the npz carries K)")
        tracks = load_tracks_npz(args.tracks)
        source = str(args.tracks)
    else:
        K = _intrinsics(args)
        if int(args.max_frames) < 2 or int(args.max_features) < 1:
            raise ValueError("--max-frames: expected >= 2; --max-features: expected >= 1")
        tracks = None
        source = str(args.video)
    mode = args.mode
    if tracks is not None:
        if mode is None:
            mode = "rgbd" if tracks.xyz is not None else "monocular"
        if mode == "rgbd" and tracks.xyz is None:
            raise ValueError(f"--mode rgbd: {args.tracks} has no 'xyz' (depth); use monocular")
    elif mode is None:
        mode = "rgbd" if args.depth is not None else "monocular"
    elif mode == "rgbd" and args.depth is None:
        raise ValueError("--mode rgbd: needs --depth with --video")
    out, staging, created = prepare_out_dir(args.out)
    try:
        files = []
        if tracks is None:
            tracks = read_video(
                args.video,
                K,
                depth_path=args.depth,
                max_frames=int(args.max_frames),
                max_features=int(args.max_features),
            )
            save_tracks_npz(staging / "tracks.npz", tracks)
            files.append("tracks.npz")
            # Analyse exactly what was saved, so --tracks DIR/tracks.npz repeats the run.
            tracks = load_tracks_npz(staging / "tracks.npz")
        print(
            f"ipm analyze: {source}: {tracks.num_features} features x {tracks.num_frames} "
            f"frames, mode {mode}",
            flush=True,
        )
        model, labels, times, seg = analyze_tracks(tracks, mode=mode, seed=int(args.seed))
        if model.ok and model.bodies:
            try:
                write_object_model(model, staging, name="model")
                files += sorted(p.name for p in staging.iterdir() if p.name.startswith("model"))
            except ValueError as e:
                print(f"model: not written ({e})")
        if tracks.first_image is not None:
            files += save_interaction_overlays(
                staging, "interaction_01", tracks=tracks, labels=labels, model=model
            )
        stage = times.as_dict()
        report = build_report(
            command="analyze",
            mode=mode,
            frame="camera",
            object_name=source,
            model=model,
            features=features_to_json(tracks, labels, 0),
            interactions=[
                {
                    "index": 0,
                    "action": None,
                    "link": None,
                    "phase": "recorded",
                    "status": "",
                    "sim_time_s": float(tracks.t[-1] - tracks.t[0]),
                    "num_features": tracks.num_features,
                    "num_frames": tracks.num_frames,
                    "num_bodies": int(seg.num_bodies),
                    "segmentation_message": seg.message,
                    "times_s": stage,
                }
            ],
            pushes_used=0,
            stop_reason="recorded data analysed once",
            stage_times_s=stage,
            wall_time_s=time.perf_counter() - wall0,
            ground_truth=None,
            files=sorted(set(files)),
        )
        write_report(staging / "report.json", report)
        commit_out_dir(staging, out)
    except BaseException:
        abort_out_dir(staging, out, created)
        raise
    print(f"{seg.num_bodies} bodies; " + (model.message or "model found"))
    print(confidence_table(model))
    print(
        f"analysis {times.analysis:.2f} s (segmentation {times.segmentation:.2f}, shape and "
        f"motion {times.shape_motion:.2f}, kinematics {times.kinematics:.2f}, model "
        f"{times.model:.2f}); report: {out / 'report.json'}"
    )
    return 0 if model.ok else 1
