"""Metric shape and motion of one rigid body from RGB-D feature tracks ("rgbd" mode).

With depth, each tracked feature has a metric 3-D position in the camera frame of
every frame (``FeatureTracks.xyz``). The body's motion is then a rigid
registration problem per frame (thesis section 9.2.1), and the scale is known.

Depth measurements are unreliable at depth discontinuities: a feature on the
silhouette of a body can take the depth of the background in some frames, and a
tracker can drift onto another surface. Such features break the rigidity of
the body, so they are found the same way the body is (and, before that, a feature
whose depth jumps onto a body that covers it loses its 3-D track from the jump on,
:func:`drop_body_depth_jumps`, applied by
:func:`perception.shape_motion.estimate_shape_and_motion` when
``RgbdConfig.depth_jump_m`` is set, the default: RANSAC cannot reject covered features once they
outnumber the rest, as a sliding door's do on the frame behind it): per frame, a robust
registration (RANSAC over triples, :func:`perception.registration.robust_kabsch`)
of the body's structure to the observed points marks the features that do not
move with the majority as outliers in that frame. A feature that is an outlier
in too many of its frames is dropped from the body.

The algorithm (:func:`estimate_rgbd_motion`):

1. the structure ``S`` starts as the features' first-frame positions;
2. frame by frame, robust registration of ``S`` to the observed positions gives
   the pose and the per-frame inliers; a feature first seen later is added to ``S``
   by mapping its position back with the current pose;
3. the structure is re-estimated as the per-feature median of the inlier
   positions mapped back to the first frame (which averages the depth noise
   over the whole interaction), poses are refit by least squares on the
   inliers, the inliers re-tested with a tighter threshold and the poses refit,
   and this is repeated ``refinement_iterations`` times;
4. features whose inlier ratio is below ``min_inlier_ratio`` are dropped.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from perception.evidence import BodyMotion, FeatureTracks
from perception.registration import _solve, robust_kabsch, to_transform

__all__ = [
    "RgbdConfig",
    "drop_body_depth_jumps",
    "drop_depth_jumps",
    "estimate_rgbd_motion",
    "forget_unwitnessed_cuts",
]


def _check_jump_parameters(max_step_m: float, ratio: float) -> None:
    for name, value in (("max_step_m", max_step_m), ("ratio", ratio)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}: expected a finite value > 0, got {value}")


def _ray_jumps(step: np.ndarray, p: np.ndarray, max_step_m: float, ratio: float) -> np.ndarray:
    """True where a step (..., 3) from the point p (..., 3) is a jump along the viewing ray:
    its component along the ray exceeds ``max_step_m`` and ``ratio`` times the rest."""
    ray = p / np.maximum(np.linalg.norm(p, axis=-1, keepdims=True), 1e-12)
    along = np.sum(step * ray, axis=-1)
    across = np.linalg.norm(step - along[..., None] * ray, axis=-1)
    return (np.abs(along) > max_step_m) & (np.abs(along) > ratio * across)


def drop_depth_jumps(
    tracks: FeatureTracks, *, max_step_m: float = 0.01, ratio: float = 2.0
) -> FeatureTracks:
    """Forgets each feature's depth from the frame it jumps along the viewing ray.

    A tracked point that a moving body covers (a sliding door passing over the
    frame behind it, a drawer front over the cabinet) keeps its image position,
    since LK follows the texture that stays, but the depth under it becomes the
    occluder's: its 3-D point jumps towards the camera by the gap between the two
    surfaces in one frame, with hardly any sideways motion. A rigid body moving
    smoothly does not do that at 30 Hz. Such a 3-D track is one body's up to the
    jump and another's after it, and it broke the rigid-motion tests of the
    segmentation (the occluded points of a cupboard's frame came out as a third
    body). The image track is kept; only ``xyz`` is set to NaN from the jump on.

    A jump is a step between two consecutive frames with depth whose component
    along the viewing ray exceeds ``max_step_m`` and ``ratio`` times the component
    across it.

    Args:
        tracks: the tracks; without ``xyz`` they come back unchanged.
        max_step_m: the smallest jump along the ray, metres, per frame.
        ratio: how much larger than the sideways step the jump must be.

    Returns:
        The tracks with the depth after each feature's first jump unknown (the
        same object when nothing jumped).

    Raises:
        ValueError: if a parameter is not a finite positive value.
    """
    _check_jump_parameters(max_step_m, ratio)
    if tracks.xyz is None:
        return tracks
    xyz = np.array(tracks.xyz, dtype=np.float64)
    known = tracks.valid & np.all(np.isfinite(xyz), axis=2)
    changed = False
    for i in np.flatnonzero(known.sum(axis=1) >= 2):
        frames = np.flatnonzero(known[i])
        p = xyz[i, frames]
        jump = np.flatnonzero(_ray_jumps(np.diff(p, axis=0), p[:-1], max_step_m, ratio))
        if jump.size:
            xyz[i, frames[jump[0] + 1] :] = np.nan
            changed = True
    if not changed:
        return tracks
    return dataclasses.replace(tracks, xyz=xyz.astype(tracks.xyz.dtype, copy=False))


def drop_body_depth_jumps(
    xyz, valid, *, max_step_m: float = 0.01, ratio: float = 2.0, min_features: int = 3
) -> np.ndarray:
    """One body's 3-D tracks with each feature's depth forgotten from the frame its depth
    jumps along the viewing ray *relative to the body*.

    As :func:`drop_depth_jumps`, but the step tested is a feature's step between two
    consecutive frames less the body's median step in those frames, so that a body that
    moves fast towards the camera (a drawer pulled out 2 cm a frame) is not taken for
    covered, while a feature that a moving body covers (its depth jumps onto the occluder)
    still is, as long as a body's features are covered a few at a time (a door's edge
    sweeping over a frame). Frames with fewer than ``min_features`` steps compare with 0.

    Args:
        xyz: (M, T, 3) the body's feature positions in the camera frame, m, NaN unknown.
        valid: (M, T) True where the feature was tracked.
        max_step_m, ratio: as in :func:`drop_depth_jumps`.
        min_features: fewest steps in a frame for the body's median step.

    Returns:
        (M, T, 3) a copy of ``xyz`` with NaN from each feature's first jump on.

    Raises:
        ValueError: bad shapes or a parameter that is not a finite positive value.
    """
    _check_jump_parameters(max_step_m, ratio)
    xyz = np.array(xyz, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if xyz.ndim != 3 or xyz.shape[2] != 3 or valid.shape != xyz.shape[:2]:
        raise ValueError(
            f"xyz, valid: expected (M, T, 3) and (M, T), got {xyz.shape}, {valid.shape}"
        )
    if xyz.shape[1] < 2:
        return xyz
    known = valid & np.all(np.isfinite(xyz), axis=2)
    both = known[:, :-1] & known[:, 1:]
    step = np.where(both[..., None], xyz[:, 1:] - xyz[:, :-1], 0.0)
    body = np.zeros((xyz.shape[1] - 1, 3))
    enough = both.sum(axis=0) >= int(min_features)
    for t in np.flatnonzero(enough):
        body[t] = np.median(step[both[:, t], t], axis=0)
    p = np.where(both[..., None], xyz[:, :-1], 1.0)
    jump = both & _ray_jumps(step - body[None], p, max_step_m, ratio)
    for i in np.flatnonzero(jump.any(axis=1)):
        xyz[i, int(np.argmax(jump[i])) + 1 :] = np.nan
    return xyz


def forget_unwitnessed_cuts(
    motion: BodyMotion, rows, xyz, xyz_cut, valid, *, threshold: float
) -> BodyMotion:
    """Leaves out of a moving body the features whose 3-D tracks a depth jump cut before
    they had seen the body move.

    Such a feature's track, cut at the jump (:func:`drop_body_depth_jumps`), is consistent
    with the body only because the body had hardly moved yet, so it says nothing about
    belonging to it; most often it is a feature behind the body, which the body covered and
    LK then carried along (the drawers task: the bottom drawer's front, covered by the top
    drawer pulled out, joined the top drawer, whose box then reached down to the cabinet's
    frame, and the next push there slid the whole cabinet). Without the cut such a feature
    is an outlier in most frames and dropped; a static body's covered features (a cupboard's
    frame under its sliding door) are kept.

    Args:
        motion: the body's estimate from the cut tracks.
        rows: (M,) the tracks' rows given to the estimate (``motion.feature_rows`` is a
            subset).
        xyz, xyz_cut: (M, T, 3) those rows' positions before and after the cut.
        valid: (M, T) True where tracked.
        threshold: the motion, at the feature's point, that counts as seen, m.

    Returns:
        ``motion`` without those features (unchanged when there are none or it is not ok).
    """
    if not motion.ok or len(motion.feature_rows) == 0:
        return motion
    index = {int(r): k for k, r in enumerate(np.asarray(rows))}
    k = np.array([index[int(r)] for r in motion.feature_rows])
    xyz, xyz_cut = np.asarray(xyz, dtype=float)[k], np.asarray(xyz_cut, dtype=float)[k]
    valid = np.asarray(valid, dtype=bool)[k]
    known = valid & np.all(np.isfinite(xyz_cut), axis=2)
    cut = (valid & np.all(np.isfinite(xyz), axis=2) & ~known).any(axis=1)
    if not cut.any():
        return motion
    moved = np.linalg.norm(motion.trajectory() - motion.points[:, None, :], axis=2)
    moved = np.where(np.isfinite(moved), moved, 0.0)
    drop = (
        cut
        & (moved.max(axis=1) > threshold)
        & (np.where(known, moved, 0.0).max(axis=1) <= threshold)
    )
    if not drop.any():
        return motion
    return dataclasses.replace(
        motion, feature_rows=motion.feature_rows[~drop], points=motion.points[~drop]
    )


@dataclass(frozen=True, kw_only=True)
class RgbdConfig:
    """Parameters of the RGB-D shape-and-motion estimate.

    Fields:
        min_features: fewest features a body needs (thesis 9.2.1: 6 for a
            reliable closed-form registration).
        min_points_per_frame: fewest inlier points for a pose in one frame.
        inlier_threshold: RANSAC inlier distance, metres (a few times the depth
            noise; 1 cm suits the 1-2 mm noise of a simulated or structured-light
            sensor at < 1.5 m).
        ransac_iterations: random triples per frame.
        refinement_iterations: structure/pose alternations after the first pass.
        refine_threshold: inlier distance for the refined structure, metres (the
            refined structure is much less noisy than a single frame).
        min_inlier_ratio: a feature that is an inlier in fewer than this share of
            the frames where it is seen is dropped from the body.
        max_depth: positions farther than this from the camera are ignored, metres.
        depth_jump_m: each feature's 3-D track ends where its depth jumps along the
            viewing ray by more than this in one frame relative to its body (a moving
            body covered it: :func:`drop_body_depth_jumps`), and a feature so cut before
            it had seen its moving body move is left out of the body
            (:func:`forget_unwitnessed_cuts`); 0 keeps every depth. Why: without it, the
            cupboard's frame features that the sliding door covered (176 of 237 by the
            push's end, tasks seed 1) went on with the door in 3-D and pulled the static
            frame's pose 2 cm off for ten frames, so the frame counted as moving and the
            model hung the cabinet from the door. Relative to the body because the plain
            test (:func:`drop_depth_jumps`) also cut a pulled drawer's features (2 cm a
            frame towards the camera). Measured (benchmarks/results/tasks.md): session 10,
            the cut alone, cupboard 5/10 -> 8/10 but the drawers worse (their covered
            bottom front joined the pulled top drawer); session 12, with the unwitnessed
            cuts left out, the default (1 cm).
    """

    min_features: int = 6
    min_points_per_frame: int = 6
    inlier_threshold: float = 0.01
    ransac_iterations: int = 100
    refinement_iterations: int = 2
    refine_threshold: float = 0.006
    min_inlier_ratio: float = 0.6
    max_depth: float = 10.0
    depth_jump_m: float = 0.01

    def __post_init__(self):
        if int(self.min_features) < 3:
            raise ValueError(f"min_features: expected >= 3, got {self.min_features}")
        if int(self.min_points_per_frame) < 3:
            raise ValueError(
                f"min_points_per_frame: expected >= 3, got {self.min_points_per_frame}"
            )
        for name in ("inlier_threshold", "refine_threshold", "max_depth"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a positive distance in m, got {value}")
        if int(self.ransac_iterations) < 1:
            raise ValueError(f"ransac_iterations: expected >= 1, got {self.ransac_iterations}")
        if int(self.refinement_iterations) < 0:
            raise ValueError(
                f"refinement_iterations: expected >= 0, got {self.refinement_iterations}"
            )
        if not 0.0 <= self.min_inlier_ratio <= 1.0:
            raise ValueError(f"min_inlier_ratio: expected in [0, 1], got {self.min_inlier_ratio}")
        if not (np.isfinite(self.depth_jump_m) and self.depth_jump_m >= 0):
            raise ValueError(
                f"depth_jump_m: expected a distance >= 0 in m (0: off), got {self.depth_jump_m}"
            )


def _failed(body: int, rows: np.ndarray, num_t: int, message: str) -> BodyMotion:
    return BodyMotion(
        body=body,
        feature_rows=rows,
        points=np.full((rows.shape[0], 3), np.nan),
        poses=np.full((num_t, 4, 4), np.nan),
        scale_known=True,
        ok=False,
        message=message,
    )


def estimate_rgbd_motion(
    xyz,
    valid,
    *,
    body: int,
    feature_rows,
    rng: np.random.Generator,
    config: RgbdConfig = RgbdConfig(),
) -> BodyMotion:
    """Estimates a body's metric structure and per-frame pose from 3-D feature tracks.

    Args:
        xyz: (M, T, 3) the body's feature positions in the (static) camera frame of
            each frame, metres; NaN where unknown.
        valid: (M, T) bool, True where the feature was tracked.
        body: the body index, copied into the result.
        feature_rows: (M,) rows of these features in the full ``FeatureTracks``.
        rng: random generator for RANSAC.
        config: the parameters.

    Returns:
        A ``BodyMotion`` (``scale_known=True``) whose ``feature_rows`` keep only the
        features consistent with a rigid motion, ``points`` their refined
        first-frame positions and ``poses`` the per-frame motion (identity in
        frame 0, NaN where a frame had too few inliers). ``ok=False`` with a message
        when the body has fewer than ``config.min_features`` usable features or too
        few in the first frame.

    Raises:
        ValueError: on malformed input (shapes, infinite values, missing rng).
    """
    xyz = np.array(xyz, dtype=np.float64)
    if xyz.ndim != 3 or xyz.shape[2] != 3:
        raise ValueError(f"xyz: expected shape (M, T, 3), got {xyz.shape}")
    m, num_t, _ = xyz.shape
    valid = np.asarray(valid, dtype=bool)
    if valid.shape != (m, num_t):
        raise ValueError(f"valid: expected shape {(m, num_t)}, got {valid.shape}")
    rows = np.asarray(feature_rows, dtype=np.int64)
    if rows.shape != (m,):
        raise ValueError(f"feature_rows: expected shape ({m},), got {rows.shape}")
    if np.any(np.isinf(xyz)):
        raise ValueError("xyz: infinite values are not allowed (use NaN for missing)")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    if num_t == 0:
        raise ValueError("xyz: expected at least one frame, got 0")

    # Usable observations: tracked, finite, in front of the camera and not too far.
    seen = valid & np.all(np.isfinite(xyz), axis=2)
    depth = np.where(seen, xyz[..., 2], np.nan)
    with np.errstate(invalid="ignore"):
        seen &= (depth > 1e-6) & (depth < config.max_depth)
    xyz[~seen] = np.nan
    if m < config.min_features:
        return _failed(
            body, rows, num_t, f"{m} features, at least {config.min_features} are needed"
        )
    if seen[:, 0].sum() < config.min_features:
        return _failed(
            body,
            rows,
            num_t,
            f"{int(seen[:, 0].sum())} features with depth in the first frame, "
            f"at least {config.min_features} are needed",
        )

    structure = xyz[:, 0].copy()  # (M, 3), NaN for features not seen in frame 0
    poses = np.full((num_t, 4, 4), np.nan)
    inlier = np.zeros((m, num_t), dtype=bool)
    poses[0] = np.eye(4)
    # Pass 1: sequential robust registration; late features join the structure.
    for k in range(num_t):
        known = np.all(np.isfinite(structure), axis=1)
        common = known & seen[:, k]
        if common.sum() < config.min_points_per_frame:
            continue
        try:
            res = robust_kabsch(
                structure[common],
                xyz[common, k],
                rng=rng,
                threshold=config.inlier_threshold,
                iterations=config.ransac_iterations,
                min_inliers=config.min_points_per_frame,
            )
        except ValueError:
            continue
        if k == 0:
            # Frame 0 is the reference by definition; its outliers show up later.
            X = np.eye(4)
            inlier[common, 0] = True
        else:
            X = to_transform(res.R, res.t)
            inlier[np.flatnonzero(common)[res.inliers], k] = True
        poses[k] = X
        new = seen[:, k] & ~known
        if np.any(new):
            Xinv = np.linalg.inv(X)
            structure[new] = xyz[new, k] @ Xinv[:3, :3].T + Xinv[:3, 3]

    # Refinement: structure as the median of the inliers mapped back; each pose is
    # refit on its frame's inliers among the reliable features (those whose
    # structure came from inliers), the inliers re-tested against the tighter
    # threshold, and the pose refit once more.
    threshold = config.refine_threshold
    for _ in range(int(config.refinement_iterations)):
        structure, reliable = _median_structure(xyz, inlier, poses, structure)
        known = np.all(np.isfinite(structure), axis=1)
        for k in range(num_t):
            obs = known & seen[:, k]
            if k == 0:
                r = np.linalg.norm(structure[obs] - xyz[obs, 0], axis=1)
                inlier[:, 0] = False
                inlier[obs, 0] = r < threshold
                continue
            if not np.all(np.isfinite(poses[k])):
                continue
            use = obs & inlier[:, k] & reliable
            for _step in range(2):
                if use.sum() < config.min_points_per_frame:
                    poses[k] = np.nan
                    break
                try:
                    _, R, t = _solve(structure[use], xyz[use, k], np.ones(use.sum()), False)
                except ValueError:
                    poses[k] = np.nan
                    break
                poses[k] = to_transform(R, t)
                r = np.linalg.norm(structure[obs] @ R.T + t - xyz[obs, k], axis=1)
                inlier[:, k] = False
                inlier[np.flatnonzero(obs)[r < threshold], k] = True
                use = inlier[:, k] & reliable
    structure, _ = _median_structure(xyz, inlier, poses, structure)

    n_seen = seen.sum(axis=1)
    ratio = inlier.sum(axis=1) / np.maximum(n_seen, 1)
    keep = (ratio >= config.min_inlier_ratio) & np.all(np.isfinite(structure), axis=1)
    if keep.sum() < config.min_features:
        return _failed(
            body,
            rows,
            num_t,
            f"{int(keep.sum())} features move rigidly with the body, "
            f"at least {config.min_features} are needed",
        )
    # Final pose refit on the kept features only.
    for k in range(1, num_t):
        if not np.all(np.isfinite(poses[k])):
            continue
        use = keep & seen[:, k] & inlier[:, k]
        if use.sum() < config.min_points_per_frame:
            poses[k] = np.nan
            continue
        try:
            _, R, t = _solve(structure[use], xyz[use, k], np.ones(use.sum()), False)
        except ValueError:
            poses[k] = np.nan
            continue
        poses[k] = to_transform(R, t)
    dropped = int(m - keep.sum())
    missing = int(np.sum(~np.all(np.isfinite(poses), axis=(1, 2))))
    message = f"{int(keep.sum())} features, {dropped} dropped as depth/track outliers"
    if missing:
        message += f"; no pose in {missing} of {num_t} frames"
    return BodyMotion(
        body=body,
        feature_rows=rows[keep],
        points=structure[keep],
        poses=poses,
        scale_known=True,
        ok=True,
        message=message,
    )


def _median_structure(xyz, inlier, poses, fallback):
    """Per-feature median of the inlier positions mapped back to the first frame.

    Returns the structure and a (M,) mask of the features whose structure came
    from their inliers (the others were mostly outliers and got the median of
    all their observations, to be re-tested).
    """
    m, num_t, _ = xyz.shape
    good_t = np.all(np.isfinite(poses), axis=(1, 2))
    inv = np.full_like(poses, np.nan)
    inv[good_t] = np.linalg.inv(poses[good_t])
    back = np.einsum("tij,mtj->mti", inv[:, :3, :3], xyz) + inv[None, :, :3, 3]
    observed = np.all(np.isfinite(back), axis=2) & good_t[None, :]
    use = inlier & observed
    # A feature that is an outlier in most of its frames may have had a bad
    # first-frame depth: take the median over all its observations instead, so
    # the next inlier test can recover it.
    mostly_out = use.sum(axis=1) < 0.5 * observed.sum(axis=1)
    use[mostly_out] = observed[mostly_out]
    back[~use] = np.nan
    out = fallback.copy()
    has = use.any(axis=1)
    if np.any(has):
        out[has] = np.nanmedian(back[has], axis=1)
    return out, ~mostly_out & has
