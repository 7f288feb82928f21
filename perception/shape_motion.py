"""Factor 2 of the pipeline: the 3-D shape and motion of every rigid body (thesis ch. 8).

:func:`estimate_shape_and_motion` takes the feature tracks and the rigid-body
segmentation and returns one :class:`~perception.evidence.BodyMotion` per body,
in one of two modes:

* ``"rgbd"``: the tracks carry metric 3-D positions from depth; each body's pose
  per frame is a robust registration (:mod:`perception.rgbd`), scale known; with
  ``RgbdConfig.depth_jump_m`` set (the default), a feature's 3-D track ends where its
  depth jumps relative to its body (a moving body covered it), and a feature so cut
  before it had seen its moving body move is left out of it.
* ``"monocular"``: the thesis's method from image positions alone: key frames,
  bundle adjustment and an extended Kalman filter (:mod:`perception.sfm`), up to
  an unknown scale per body (each body's structure has mean depth 1). When a body is
  static (identity motion: the camera is fixed to it), every other body's motion is
  refitted relative to the camera with one degree of freedom where that explains the
  image tracks (:func:`perception.sfm.refine_one_dof`; beyond the thesis: it removes
  the depth-relief ambiguity of bodies that move only a few pixels).

A body with too little evidence (too few features, no motion, no parallax) gets
``ok=False`` and a message; that is never an exception. Malformed input (ids
that are not in the tracks, an RGB-D request without depth, a bad mode) raises
``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from perception.evidence import BodyMotion, BodyMotions, FeatureTracks, Segmentation
from perception.rgbd import (
    RgbdConfig,
    drop_body_depth_jumps,
    estimate_rgbd_motion,
    forget_unwitnessed_cuts,
)
from perception.sfm import MonocularConfig, estimate_monocular_motion, refine_one_dof

__all__ = ["MODES", "ShapeMotionConfig", "estimate_shape_and_motion"]

#: The supported modes.
MODES = ("rgbd", "monocular")


@dataclass(frozen=True, kw_only=True)
class ShapeMotionConfig:
    """Parameters of shape-and-motion estimation.

    Fields:
        rgbd: parameters of the RGB-D mode.
        monocular: parameters of the monocular mode (thesis values as defaults).
        seed: seed of the random generator for RANSAC (one generator per call,
            so a call is a pure function of its inputs).
    """

    rgbd: RgbdConfig = field(default_factory=RgbdConfig)
    monocular: MonocularConfig = field(default_factory=MonocularConfig)
    seed: int = 0


def _rows_of(tracks: FeatureTracks, segmentation: Segmentation) -> np.ndarray:
    """Row in ``tracks`` of each feature of ``segmentation``; ValueError when missing."""
    order = np.argsort(tracks.ids)
    sorted_ids = tracks.ids[order]
    pos = np.searchsorted(sorted_ids, segmentation.feature_ids)
    pos = np.clip(pos, 0, max(len(sorted_ids) - 1, 0))
    if len(sorted_ids) == 0:
        found = np.zeros(len(segmentation.feature_ids), dtype=bool)
    else:
        found = sorted_ids[pos] == segmentation.feature_ids
    if not np.all(found):
        missing = segmentation.feature_ids[~found][:5]
        raise ValueError(
            f"segmentation.feature_ids: {int(np.sum(~found))} ids are not in tracks.ids "
            f"(e.g. {missing.tolist()})"
        )
    return order[pos] if len(sorted_ids) else np.zeros(0, dtype=np.int64)


def estimate_shape_and_motion(
    tracks: FeatureTracks,
    segmentation: Segmentation,
    *,
    mode: str = "rgbd",
    config: ShapeMotionConfig = ShapeMotionConfig(),
) -> BodyMotions:
    """Estimates the shape and per-frame motion of every body of a segmentation.

    Args:
        tracks: the feature tracks (``xyz`` required for ``mode="rgbd"``).
        segmentation: features grouped into bodies (ids as in ``tracks.ids``;
            label -1 features are ignored).
        mode: ``"rgbd"`` (metric, needs depth) or ``"monocular"`` (up to scale).
        config: the parameters.

    Returns:
        ``BodyMotions`` with one ``BodyMotion`` per body in body-index order, the
        tracks' timestamps, the mode and the camera pose ``tracks.X_WC``. Poses map
        each body's first-frame points (camera frame of frame 0) to frame t.

    Raises:
        ValueError: for a mode not in ``MODES``, wrong argument types, segmentation
            ids missing from the tracks, or ``mode="rgbd"`` without ``tracks.xyz``.
    """
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
    if not isinstance(tracks, FeatureTracks):
        raise ValueError(f"tracks: expected a FeatureTracks, got {type(tracks).__name__}")
    if not isinstance(segmentation, Segmentation):
        raise ValueError(
            f"segmentation: expected a Segmentation, got {type(segmentation).__name__}"
        )
    if not isinstance(config, ShapeMotionConfig):
        raise ValueError(f"config: expected a ShapeMotionConfig, got {type(config).__name__}")
    if mode == "rgbd" and tracks.xyz is None:
        raise ValueError(
            "tracks.xyz: mode 'rgbd' needs the tracks' 3-D positions from depth, got None "
            "(use mode='monocular' for image-only tracks)"
        )
    rows_all = _rows_of(tracks, segmentation)
    rng = np.random.default_rng(config.seed)
    num_t = tracks.num_frames
    bodies: list[BodyMotion] = []
    for b in range(segmentation.num_bodies):
        rows = rows_all[segmentation.labels == b]
        if not segmentation.ok:
            bodies.append(
                BodyMotion(
                    body=b,
                    feature_rows=rows,
                    points=np.full((len(rows), 3), np.nan),
                    poses=np.full((num_t, 4, 4), np.nan),
                    scale_known=mode == "rgbd",
                    ok=False,
                    message=f"segmentation not ok: {segmentation.message}",
                )
            )
            continue
        if mode == "rgbd":
            xyz = tracks.xyz[rows]
            if config.rgbd.depth_jump_m > 0:
                xyz = drop_body_depth_jumps(
                    xyz, tracks.valid[rows], max_step_m=float(config.rgbd.depth_jump_m)
                )
            motion = estimate_rgbd_motion(
                xyz,
                tracks.valid[rows],
                body=b,
                feature_rows=rows,
                rng=rng,
                config=config.rgbd,
            )
            if config.rgbd.depth_jump_m > 0:
                motion = forget_unwitnessed_cuts(
                    motion,
                    rows,
                    tracks.xyz[rows],
                    xyz,
                    tracks.valid[rows],
                    threshold=config.rgbd.inlier_threshold,
                )
        else:
            motion, _ = estimate_monocular_motion(
                tracks.uv[rows],
                tracks.valid[rows],
                tracks.t,
                tracks.K,
                body=b,
                feature_rows=rows,
                config=config.monocular,
            )
        bodies.append(motion)
    if mode == "monocular" and config.monocular.one_dof:
        static = [
            bm.ok and bool(np.allclose(bm.poses, np.eye(4)[None], atol=1e-12)) for bm in bodies
        ]
        if any(static):
            for b, bm in enumerate(bodies):
                if static[b] or not segmentation.ok:
                    continue
                rows = rows_all[segmentation.labels == b]
                bodies[b], _ = refine_one_dof(
                    tracks.uv[rows],
                    tracks.valid[rows],
                    tracks.t,
                    tracks.K,
                    bm,
                    body=b,
                    feature_rows=rows,
                    config=config.monocular,
                )
    return BodyMotions(bodies=tuple(bodies), t=tracks.t, mode=mode, X_WC=tracks.X_WC)
