"""The kinematic constraint between two rigid bodies from their 3-D motion (thesis ch. 9).

Given the 3-D point trajectories of two bodies ``B1`` (the reference) and ``B2``:

1. the pose of ``B1`` in every frame by closed-form registration (SVD/Kabsch with the
   reflection fix, at least 6 points, section 9.1.1), made robust to outlier features by
   re-fitting on the points whose residual is within three robust standard deviations
   (a private version batched over all frames at once: the scale search below runs it
   101 times per pair; ``perception.registration`` holds the per-pair functions);
2. the relative motion ``B2'``: ``B2`` with ``B1``'s motion removed, i.e. ``B2`` expressed
   in ``B1``'s first frame (section 9.1.2);
3. the three confidences of section 9.2 and their merge (9.2.4):

   * prismatic (9.2.1): the relative trajectories are translated to a common origin and a
     cylinder of radius 5 % of the longest trajectory is fitted around them; confidence =
     length of trajectory inside / total length;
   * revolute (9.2.2): a plane is fitted to each trajectory, the trajectory is rotated
     into the x-y plane, a least-squares circle is fitted and the trajectory normalized to
     the unit circle; confidence = share of the points whose normalized radius is in
     ``[1 - c, 1 + c]``, ``c = 0.03``; the axis is the line closest to all circle centres
     (direction: the plane normals averaged);
   * rigid (9.2.3): ``1 - Rel(B1, B2) / min(dist(B1), dist(B2))``;
   * merge: ``p_rigid = r``, ``p_prismatic = (1-r) p``, ``p_revolute = (1-r)(1-p) v``,
     ``p_disconnected = (1-r)(1-p)(1-v)``; the highest wins;

4. the joint's axis, a point on it (revolute), the joint coordinate in every frame and its
   observed range;
5. monocular mode (section 9.3): the relative scale ``k = lambda1 / lambda2`` is searched
   in ``[0.5, 1.5]`` with step 0.01 and the ``k`` that maximizes the confidence of one of
   the constraints (the largest unmerged rigid, prismatic or revolute confidence) is kept.
   Those confidences saturate at 1 over a range of ``k``; among the ``k`` of the same
   best model within 0.01 of the best (0.05 for prismatic), the one with the smallest
   residual of that model wins (then the one nearest 1). When
   ``B1`` does not rotate, a wrong ``k`` only rescales the relative motion and the scale
   is not observable: the search then returns ``k`` nearest 1.

Choices where the thesis is silent or where a literal reading fails on noisy data (all
configurable in :class:`JointFittingConfig`):

* "distance travelled" ``dist(B)`` and ``Rel(B1, B2)`` are the largest RMS displacement
  of the body's points from the first frame, computed from the registered poses (so
  feature noise averages out instead of accumulating along a path length);
* the "longest trajectory" is a high quantile (0.9) of the trajectory lengths, so a few
  outlier features cannot inflate the cylinder;
* the trajectories are translated to the common origin by removing each trajectory's
  temporal mean (an "arbitrary" origin in the thesis's words, and the one that best
  superimposes identical trajectories); a sample is inside the cylinder when it is within
  the radius of the cylinder axis **and** of the common (median) trajectory at that frame
  (Fig. 9.3: for a prismatic joint the translated trajectories are *identical* and linear;
  without the second test a small door rotation, whose translated arcs are scaled copies
  of one another, passes as prismatic);
* the cylinder radius and the unit-circle interval are widened to 2 standard deviations of
  the feature noise measured on the data (the residuals of ``B2'`` about its own rigid
  motion, or the frame-to-frame jitter of the relative trajectories, which also carries
  ``B1``'s pose noise, if larger) when that is larger than 5 % / ``c`` (the thesis's
  values fit its noise; with 3 mm noise and a 10 cm radius, a fixed 3 % rejects half of
  a true circle's points);
* the prismatic and revolute shares are weighted by trajectory length (points near a
  revolute axis trace arcs shorter than the noise and say nothing about the joint);
* a revolute point also has to be on a circle about the *common* rotation axis of the
  relative poses (distance from it and position along it constant within the interval):
  per-trajectory circles alone accept any smooth short arc, e.g. a screw-like free motion;
* a revolute fit needs a relative rotation (90th percentile over the frames) of at least
  ``min_revolute_angle`` (3 degrees) and above the rotation noise floor: a noisy straight
  or tiny motion is otherwise fitted by a circle of huge radius and would win by accident;
  conversely a prismatic joint allows at most ``max_prismatic_angle`` (3 degrees, or the
  noise floor if larger) of relative rotation (a long, gently curved path otherwise fits
  the cylinder). The two bounds are equal: with a gap between them (5 degrees had been the
  revolute bound), a door swung 4 degrees could be neither and came out "disconnected"
  with confidence 1;
* the reported revolute axis and the joint coordinates are refined from the relative
  poses (rotation axis of the relative rotations; the point on it by least squares on
  ``(I - R) p = t``); the circle-centre axis of the thesis is kept as ``axis_circles`` /
  ``point_circles`` for comparison;
* the rigid confidence of eq. 9.15 is capped by the significance of the relative motion:
  1 at the motion threshold, 0 at twice it (the ratio alone rates a clear hinge motion as
  mostly rigid when the whole object moved much more, which merges real links);
* "no relative motion" (relative displacement below the motion threshold while a body
  moved) is a rigid connection with confidence 1; no motion of either body, fewer than 6
  points, collinear points or fewer than 3 usable frames give ``ok=False`` with a reason.

Frames: every returned vector is in the coordinates of the input points (for
``BodyMotion`` input: the camera frame of the first frame), which are also ``B1``'s
first-frame coordinates.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from perception.evidence import JOINT_TYPES, BodyMotion, DiscoveredJoint, as_frozen_array

__all__ = [
    "JointFit",
    "JointFittingConfig",
    "body_poses",
    "fit_joint",
    "fit_joint_from_motions",
    "merge_confidences",
    "prismatic_confidence",
    "relative_trajectories",
    "revolute_confidence",
    "rigid_confidence",
]


@dataclass(frozen=True, kw_only=True)
class JointFittingConfig:
    """Parameters of the joint fit; the thesis values are the defaults.

    Fields:
        min_points: fewest points of a body for a registration (thesis: 6).
        min_frames: fewest frames with a pose of both bodies (3 points make a plane).
        cylinder_radius_fraction: prismatic cylinder radius as a fraction of the
            longest trajectory (thesis: 0.05).
        longest_quantile: the quantile of the trajectory lengths taken as "the longest
            trajectory" (1.0 = the literal maximum; 0.9 resists outlier features).
        revolute_interval: ``c`` of the unit-circle interval ``[1-c, 1+c]`` (thesis: 0.03).
        weight_by_length: weight the prismatic and revolute shares by trajectory length
            (False: every revolute point counts the same, as in eq. 9.14).
        noise_sigmas: the cylinder radius and the unit-circle interval are widened to at
            least this many standard deviations of the feature noise measured on the data
            (registration residuals); 0 = the thesis's fixed 5 % and c only.
        min_revolute_angle: smallest relative rotation, radians, for a revolute fit.
        max_prismatic_angle: largest relative rotation, radians, for a prismatic joint
            (a prismatic joint does not rotate; without this gate a long, gently curved
            relative path fits the 5 % cylinder).
        rigid_significance: the rigid confidence falls linearly from 1 at a relative motion
            of one motion threshold to 0 at this many thresholds (> 1), and is at most the
            thesis's ratio ``1 - Rel / min(dist)``.
        min_motion: absolute motion threshold, metres (only used when the scale is known).
        min_motion_fraction: motion threshold as a fraction of the larger body extent.
        collinear_tolerance: a body whose second principal extent is below this fraction
            of its first is collinear (rotation about its line is unobservable).
        trim_sigmas: outlier features: residual above this many robust standard
            deviations of a registration are dropped and the fit repeated.
        trim_iterations: how often the registration is re-fitted on the inliers.
        scale_min, scale_max, scale_step: the relative-scale search range (thesis:
            0.5, 1.5, 0.01).
        scale_tie: scales whose best confidence is within this of the maximum (and of the
            same model) count as ties, broken by that model's residual.
        scale_tie_prismatic: the same window when the best model is prismatic.
    """

    min_points: int = 6
    min_frames: int = 3
    cylinder_radius_fraction: float = 0.05
    longest_quantile: float = 0.9
    revolute_interval: float = 0.03
    weight_by_length: bool = True
    noise_sigmas: float = 2.0
    min_revolute_angle: float = float(np.deg2rad(3.0))
    max_prismatic_angle: float = float(np.deg2rad(3.0))
    rigid_significance: float = 2.0
    min_motion: float = 0.003
    min_motion_fraction: float = 0.02
    collinear_tolerance: float = 0.02
    trim_sigmas: float = 3.0
    trim_iterations: int = 2
    scale_min: float = 0.5
    scale_max: float = 1.5
    scale_step: float = 0.01
    scale_tie: float = 0.01
    scale_tie_prismatic: float = 0.05

    def __post_init__(self):
        if int(self.min_points) < 3:
            raise ValueError(f"min_points: expected >= 3, got {self.min_points}")
        if int(self.min_frames) < 2:
            raise ValueError(f"min_frames: expected >= 2, got {self.min_frames}")
        for name in ("cylinder_radius_fraction", "revolute_interval", "collinear_tolerance"):
            v = getattr(self, name)
            if not 0 < v < 1:
                raise ValueError(f"{name}: expected a fraction in (0, 1), got {v}")
        if not 0 < self.longest_quantile <= 1:
            raise ValueError(f"longest_quantile: expected (0, 1], got {self.longest_quantile}")
        if not self.rigid_significance > 1:
            raise ValueError(f"rigid_significance: expected > 1, got {self.rigid_significance}")
        if self.min_motion < 0 or self.min_motion_fraction < 0:
            raise ValueError("min_motion, min_motion_fraction: expected non-negative values")
        if not 0 < self.scale_min <= self.scale_max or self.scale_step <= 0:
            raise ValueError(
                f"scale_min, scale_max, scale_step: expected 0 < min <= max and step > 0, got "
                f"{self.scale_min}, {self.scale_max}, {self.scale_step}"
            )


@dataclass(frozen=True, kw_only=True)
class JointFit:
    """The perceived relation of body ``B2`` to body ``B1``.

    Fields:
        ok: False when there was not enough evidence; ``message`` says why.
        message: a human-readable status.
        type: the winning joint type (one of ``JOINT_TYPES``), None when not ok.
        confidences: (4,) merged confidences in ``JOINT_TYPES`` order (zeros when not ok).
        raw: (3,) the unmerged confidences (rigid r, prismatic p, revolute v).
        axis: (3,) unit joint axis (prismatic: the translation direction; revolute: the
            rotation axis, right-handed with ``q``), NaN for rigid/disconnected.
        point: (3,) the point on a revolute axis nearest ``B2``'s centroid, NaN otherwise.
        axis_circles, point_circles: the revolute axis as the thesis computes it (normals
            of the trajectory planes averaged, point from the circle centres), NaN if none.
        q: (T,) joint coordinate per frame relative to frame 0 (radians or metres, in the
            units of the points), NaN where unknown or for rigid/disconnected joints.
        q_range: (2,) observed [min, max] of ``q`` (zeros when there is no ``q``).
        relative_poses: (T, 4, 4) motion of ``B2`` in ``B1``'s first frame, ``p'_t =
            Y[t] p'_0`` (NaN where unknown).
        relative_scale: the relative scale ``k`` applied to ``B2`` (1 for metric input).
        motion: (3,) ``dist(B1)``, ``dist(B2)``, ``Rel(B1, B2)`` in the points' units.
        residuals: (3,) a residual of each model (rigid, prismatic, revolute; NaN where not
            fitted); ``residual`` is the winning type's (inf for disconnected).
        residual: a residual of the winning model (rigid: ``Rel / min(dist)``;
            prismatic: RMS distance of the median trajectory from the cylinder axis in the
            points' units; revolute: length-weighted
            RMS deviation from circles about the common axis, over ``c``); smaller is
            better. It breaks ties of
            the confidence in the scale search (a saturated confidence does not pick a k).
    """

    ok: bool
    message: str = ""
    type: str | None = None
    confidences: np.ndarray = field(default_factory=lambda: np.zeros(4))
    raw: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    point: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    axis_circles: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    point_circles: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    q: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q_range: np.ndarray = field(default_factory=lambda: np.zeros(2))
    relative_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    relative_scale: float = 1.0
    motion: np.ndarray = field(default_factory=lambda: np.zeros(3))
    residual: float = float("inf")
    residuals: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))

    def __post_init__(self):
        if self.type is not None and self.type not in JOINT_TYPES:
            raise ValueError(f"type: expected one of {JOINT_TYPES} or None, got {self.type!r}")
        for name in (
            "confidences",
            "raw",
            "axis",
            "point",
            "axis_circles",
            "point_circles",
            "q",
            "q_range",
            "relative_poses",
            "motion",
            "residuals",
        ):
            object.__setattr__(self, name, as_frozen_array(name, getattr(self, name)))

    def to_discovered_joint(self, parent: int, child: int) -> DiscoveredJoint:
        """This fit as a ``DiscoveredJoint`` between body ids ``parent`` (B1) and ``child``.

        Raises:
            ValueError: if the fit is not ok (there is no joint to report).
        """
        if not self.ok or self.type is None:
            raise ValueError(f"fit: not enough evidence for a joint ({self.message})")
        moving = self.type in ("prismatic", "revolute")
        return DiscoveredJoint(
            parent=parent,
            child=child,
            type=self.type,
            confidences=np.clip(self.confidences, 0.0, 1.0),
            axis=self.axis if moving else np.full(3, np.nan),
            point=self.point if self.type == "revolute" else np.full(3, np.nan),
            q_range=self.q_range if moving else np.zeros(2),
            q=self.q if moving else None,
        )


# --------------------------------------------------------------------------------------
# Registration (batched over frames, trimmed).
# --------------------------------------------------------------------------------------


def _check_trajectories(name: str, value) -> np.ndarray:
    traj = np.asarray(value, dtype=np.float64)
    if traj.ndim != 3 or traj.shape[2] != 3:
        raise ValueError(f"{name}: expected shape (M, T, 3), got {traj.shape}")
    if np.any(np.isinf(traj)):
        raise ValueError(f"{name}: infinite values are not allowed (use NaN for missing)")
    return traj


def _kabsch_batched(P: np.ndarray, Q: np.ndarray, W: np.ndarray):
    """Weighted Kabsch per frame: ``Q[t] ~ R[t] P + t[t]``.

    Args:
        P: (M, 3) reference points (finite where any weight is positive).
        Q: (T, M, 3) target points (finite where W > 0).
        W: (T, M) non-negative weights.

    Returns:
        (R (T, 3, 3), t (T, 3)); rows with zero total weight are NaN.
    """
    sw = W.sum(axis=1)
    good = sw > 0
    safe = np.where(good, sw, 1.0)
    P0 = np.nan_to_num(P)
    Q0 = np.nan_to_num(Q)
    pc = (W @ P0) / safe[:, None]  # (T, 3)
    qc = np.einsum("tm,tmi->ti", W, Q0) / safe[:, None]
    Pc = P0[None, :, :] - pc[:, None, :]
    Qc = Q0 - qc[:, None, :]
    H = np.einsum("tm,tmi,tmj->tij", W, Pc, Qc)
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2)
    Ut = np.swapaxes(U, 1, 2)
    d = np.sign(np.linalg.det(V @ Ut))
    d[d == 0] = 1.0
    D = np.tile(np.eye(3), (H.shape[0], 1, 1))
    D[:, 2, 2] = d  # reflection fix: flip the least significant direction
    R = V @ D @ Ut
    t = qc - np.einsum("tij,tj->ti", R, pc)
    R[~good] = np.nan
    t[~good] = np.nan
    return R, t


def _register(traj: np.ndarray, config: JointFittingConfig, scale: float):
    """Trimmed per-frame registration of ``traj`` (M, T, 3) to its first frame.

    Returns:
        (R (T,3,3), t (T,3), inliers (T, M) bool); NaN poses where fewer than
        ``min_points`` inliers are visible in both frame 0 and frame t.
    """
    P = traj[:, 0, :]
    Q = np.swapaxes(traj, 0, 1)  # (T, M, 3)
    valid = np.all(np.isfinite(Q), axis=2) & np.all(np.isfinite(P), axis=1)[None, :]
    W = valid.astype(float)
    floor = 1e-9 + 1e-6 * scale
    R, t = _kabsch_batched(P, Q, W)
    for _ in range(int(config.trim_iterations)):
        pred = (
            np.einsum("tij,mj->tmi", np.nan_to_num(R), np.nan_to_num(P))
            + np.nan_to_num(t)[:, None, :]
        )
        res = np.linalg.norm(np.nan_to_num(Q) - pred, axis=2)
        res_masked = np.where(valid, res, np.nan)
        med = _nanmedian(res_masked, axis=1)
        sigma = 1.4826 * np.nan_to_num(med)
        keep = valid & (res <= np.maximum(config.trim_sigmas * sigma, floor)[:, None])
        W = keep.astype(float)
        R, t = _kabsch_batched(P, Q, W)
    enough = W.sum(axis=1) >= config.min_points
    R[~enough] = np.nan
    t[~enough] = np.nan
    return R, t, W > 0


def _nanmedian(x: np.ndarray, axis: int) -> np.ndarray:
    """``numpy.nanmedian`` without the all-NaN-slice warning (such slices stay NaN)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(x, axis=axis)


def _jitter(traj: np.ndarray) -> float:
    """Per-axis noise of (M, T, 3) trajectories from their second temporal differences."""
    if traj.shape[1] < 3:
        return 0.0
    d2 = traj[:, 2:] - 2.0 * traj[:, 1:-1] + traj[:, :-2]
    d2 = d2[np.all(np.isfinite(d2), axis=2)]
    if d2.size == 0:
        return 0.0
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    return float(np.sqrt(np.mean((1.4826 * mad) ** 2)) / np.sqrt(6.0))


def _extent(points: np.ndarray) -> float:
    """A robust diameter of a point set (M, 3): twice the 90th percentile radius."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    if len(pts) == 0:
        return 0.0
    c = np.median(pts, axis=0)
    return 2.0 * float(np.quantile(np.linalg.norm(pts - c, axis=1), 0.9))


def _shape_problem(points: np.ndarray, config: JointFittingConfig, name: str) -> str | None:
    """Why ``points`` (M, 3) cannot be registered, or None."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    if len(pts) < config.min_points:
        return (
            f"{name} has {len(pts)} points visible in the first frame; registration needs "
            f"at least {config.min_points}"
        )
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if s[0] <= 1e-12 or s[1] <= config.collinear_tolerance * s[0]:
        return (
            f"{name}'s points are collinear (principal extents {np.array2string(s, precision=4)}):"
            " its rotation about that line is unobservable"
        )
    return None


def body_poses(trajectories, *, config: JointFittingConfig | None = None) -> np.ndarray:
    """The pose of a rigid body in every frame relative to the first, by registration.

    Args:
        trajectories: (M, T, 3) the body's point positions, NaN where missing. Only
            points visible in frame 0 are used.
        config: the fitting parameters (``min_points``, trimming).

    Returns:
        (T, 4, 4) transforms ``X[t]`` with ``p_t ~ X[t] p_0``; NaN where fewer than
        ``min_points`` inlier points are visible in both frames.

    Raises:
        ValueError: if ``trajectories`` is not (M, T, 3) or holds infinities.
    """
    config = config or JointFittingConfig()
    traj = _check_trajectories("trajectories", trajectories)
    R, t, _ = _register(traj, config, _extent(traj[:, 0]))
    X = np.full((traj.shape[1], 4, 4), np.nan)
    X[:, :3, :3] = R
    X[:, :3, 3] = t
    good = np.all(np.isfinite(R), axis=(1, 2))
    X[good, 3, :] = [0.0, 0.0, 0.0, 1.0]
    return X


def relative_trajectories(trajectories_2, poses_1) -> np.ndarray:
    """``B2``'s trajectories with ``B1``'s motion removed (thesis 9.1.2).

    Args:
        trajectories_2: (M, T, 3) points of ``B2``, NaN where missing.
        poses_1: (T, 4, 4) motion of ``B1`` (``p_t = X[t] p_0``), NaN where unknown.

    Returns:
        (M, T, 3) ``X1[t]^-1 p2(t)``: ``B2`` in ``B1``'s first frame; NaN where either is
        unknown.

    Raises:
        ValueError: on shapes that do not match.
    """
    traj = _check_trajectories("trajectories_2", trajectories_2)
    X = np.asarray(poses_1, dtype=np.float64)
    if X.shape != (traj.shape[1], 4, 4):
        raise ValueError(f"poses_1: expected shape ({traj.shape[1]}, 4, 4), got {X.shape}")
    R = X[:, :3, :3]
    t = X[:, :3, 3]
    return np.einsum("tji,mtj->mti", R, traj - t[None, :, :])


# --------------------------------------------------------------------------------------
# The three confidences.
# --------------------------------------------------------------------------------------


def _rot_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (T, 3) of rotations (T, 3, 3) (NaN rows stay NaN)."""
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    s = np.sin(angle)
    small = s < 1e-6
    with np.errstate(all="ignore"):
        factor = np.where(small, 0.5, angle / (2.0 * np.where(small, 1.0, s)))
    out = w * factor[:, None]
    # Near pi: the axis from the symmetric part.
    near_pi = (angle > np.pi - 1e-3) & np.isfinite(angle)
    for i in np.flatnonzero(near_pi):
        B = (R[i] + np.eye(3)) / 2.0
        axis = B[np.argmax(np.diag(B))]
        axis = axis / np.linalg.norm(axis)
        out[i] = axis * angle[i]
    return out


def _lengths(D: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per-trajectory length: the largest displacement from its first sample (M,)."""
    d0 = D[:, :1, :]
    disp = np.linalg.norm(np.where(valid[..., None], D - d0, 0.0), axis=2)
    return disp.max(axis=1)


def prismatic_confidence(
    relative,
    *,
    config: JointFittingConfig | None = None,
    noise: float = 0.0,
    return_residual: bool = False,
):
    """The prismatic confidence of relative trajectories (thesis 9.2.1, eq. 9.12).

    Args:
        relative: (M, T, 3) relative trajectories of ``B2`` (NaN where missing); each
            trajectory must be valid in frame 0.
        config: the fitting parameters.
        noise: per-axis standard deviation of the feature noise (units of the points);
            the radius is at least ``noise_sigmas * sqrt(3) * noise``.

    Returns:
        ``(confidence, axis)``: the share of trajectory length inside the cylinder, in
        [0, 1], and the (3,) unit cylinder axis (NaN when there is no motion); with
        ``return_residual`` also the RMS distance of the common (median)
        trajectory from the axis, in the units of the points.

    Raises:
        ValueError: if ``relative`` is not (M, T, 3).
    """
    config = config or JointFittingConfig()
    rel = _check_trajectories("relative", relative)
    valid = np.all(np.isfinite(rel), axis=2) & np.all(np.isfinite(rel[:, :1]), axis=2)
    lengths = _lengths(np.nan_to_num(rel), valid)
    longest = float(np.quantile(lengths, config.longest_quantile)) if len(lengths) else 0.0
    if longest <= 0:
        return (0.0, np.full(3, np.nan), np.inf) if return_residual else (0.0, np.full(3, np.nan))
    radius = max(
        config.cylinder_radius_fraction * longest, config.noise_sigmas * noise * np.sqrt(3)
    )
    counts = np.maximum(valid.sum(axis=1, keepdims=True), 1)
    mean = np.where(valid[..., None], rel, 0.0).sum(axis=1, keepdims=True) / counts[..., None]
    D = np.where(valid[..., None], rel - mean, np.nan)  # common origin: temporal means
    samples = D[valid]
    _, _, Vt = np.linalg.svd(samples, full_matrices=False)
    axis = Vt[0]
    common = _nanmedian(D, axis=0)  # (T, 3)
    off_axis = np.linalg.norm(D - (D @ axis)[..., None] * axis, axis=2)
    off_common = np.linalg.norm(D - common[None], axis=2)
    inside = valid & (off_axis <= radius) & (off_common <= radius)
    share = inside.sum(axis=1) / counts[:, 0]
    w = lengths if config.weight_by_length else np.ones_like(lengths)
    confidence = float(np.sum(w * share) / max(np.sum(w), 1e-300))
    # Residual: straightness of the common (median) trajectory, whose noise is averaged
    # over the points, so that a slight curvature (a wrong relative scale) shows.
    cf = common[np.all(np.isfinite(common), axis=1)]
    residual = float(np.sqrt(np.mean(np.sum((cf - np.outer(cf @ axis, axis)) ** 2, axis=1))))
    if return_residual:
        return confidence, axis, residual
    return confidence, axis


def _circle_fits(rel: np.ndarray, valid: np.ndarray):
    """Per-trajectory plane + least-squares (Kasa) circle fits, vectorized.

    Returns:
        normals (M,3), centres (M,3), radii (M,), normalized radial deviations (M,T),
        normalized out-of-plane deviations (M,T), ok (M,) bool.
    """
    n = valid.sum(axis=1)
    cnt = np.maximum(n, 1)[:, None]
    X = np.where(valid[..., None], rel, 0.0)
    mean = X.sum(axis=1) / cnt
    Xc = np.where(valid[..., None], rel - mean[:, None, :], 0.0)
    C = np.einsum("mti,mtj->mij", Xc, Xc)
    evals, evecs = np.linalg.eigh(C)  # ascending
    normal = evecs[:, :, 0]
    e1 = evecs[:, :, 2]
    e2 = evecs[:, :, 1]
    u = np.einsum("mti,mi->mt", Xc, e1)
    v = np.einsum("mti,mi->mt", Xc, e2)
    h = np.einsum("mti,mi->mt", Xc, normal)
    # Kasa fit: [2u 2v 1] [a b c]^T = u^2 + v^2 over the valid samples.
    A = np.stack([2 * u, 2 * v, np.ones_like(u)], axis=2) * valid[..., None]
    b = (u**2 + v**2) * valid
    AtA = np.einsum("mti,mtj->mij", A, A)
    Atb = np.einsum("mti,mt->mi", A, b)
    det = np.linalg.det(AtA)
    scale = np.einsum("mii->m", AtA) ** 3 + 1e-300
    ok = (n >= 3) & (np.abs(det) > 1e-12 * scale) & (evals[:, 2] > 0)
    AtA[~ok] = np.eye(3)
    sol = np.linalg.solve(AtA, Atb[..., None])[..., 0]
    a, bb, c = sol[:, 0], sol[:, 1], sol[:, 2]
    r2 = c + a**2 + bb**2
    ok &= r2 > 0
    radius = np.sqrt(np.where(ok, r2, 1.0))
    rad = np.sqrt((u - a[:, None]) ** 2 + (v - bb[:, None]) ** 2) / radius[:, None]
    height = np.abs(h) / radius[:, None]
    centre = mean + a[:, None] * e1 + bb[:, None] * e2
    return normal, centre, radius, rad - 1.0, height, ok


def revolute_confidence(
    relative,
    *,
    config: JointFittingConfig | None = None,
    axis_line: tuple[np.ndarray, np.ndarray] | None = None,
    noise: float = 0.0,
    return_residual: bool = False,
):
    """The revolute confidence of relative trajectories (thesis 9.2.2, eq. 9.14).

    Args:
        relative: (M, T, 3) relative trajectories of ``B2`` (NaN where missing).
        config: the fitting parameters.
        axis_line: optional ``(axis, point)`` of a common rotation axis (e.g. from the
            relative poses). When given, a point also has to keep its distance from that
            line within ``[1-c, 1+c]`` of its trajectory's median distance and its position
            along the line within ``c`` of that distance: every trajectory must be a circle
            about *one* axis, not merely some circle (a screw-like free motion traces
            circle-like arcs about differing centres).
        noise: per-axis feature noise; a trajectory's interval is at least
            ``noise_sigmas * noise`` over its radius.

    Returns:
        ``(confidence, axis, point)``: the (length-weighted, see the config) share of the
        points whose normalized radius is within ``[1-c, 1+c]`` and whose distance from the
        trajectory's plane is within ``c`` radii; the axis as the averaged plane normals and
        the point on it from the circle centres (NaN when no circle could be fitted);
        with ``return_residual`` also the length-weighted RMS deviation over ``c`` (from
        the circles about ``axis_line`` when given, else from each trajectory's circle).

    Raises:
        ValueError: if ``relative`` is not (M, T, 3).
    """
    config = config or JointFittingConfig()
    rel = _check_trajectories("relative", relative)
    valid = np.all(np.isfinite(rel), axis=2)
    normal, centre, radius, dev, height, ok = _circle_fits(np.nan_to_num(rel), valid)
    nan3 = np.full(3, np.nan)
    if not np.any(ok):
        return (0.0, nan3, nan3, np.inf) if return_residual else (0.0, nan3, nan3)
    c = config.revolute_interval
    k_noise = config.noise_sigmas * noise
    c_fit = np.maximum(c, k_noise / radius)[:, None]  # the interval, widened to the noise
    inside = valid & (np.abs(dev) <= c_fit) & (height <= c_fit) & ok[:, None]
    if axis_line is not None:
        a = np.asarray(axis_line[0], dtype=float)
        a = a / np.linalg.norm(a)
        d = np.nan_to_num(rel) - np.asarray(axis_line[1], dtype=float)
        along = d @ a
        radial = np.linalg.norm(d - along[..., None] * a, axis=2)
        rho = _nanmedian(np.where(valid, radial, np.nan), axis=1)
        z0 = _nanmedian(np.where(valid, along, np.nan), axis=1)
        rho = np.where(np.isfinite(rho) & (rho > 0), rho, np.inf)
        axis_dev = np.maximum(
            np.abs(radial / rho[:, None] - 1.0),
            np.abs(along - np.nan_to_num(z0)[:, None]) / rho[:, None],
        )
        inside &= axis_dev <= np.maximum(c, k_noise / rho)[:, None]
    counts = np.maximum(valid.sum(axis=1), 1)
    share = inside.sum(axis=1) / counts
    lengths = _lengths(np.nan_to_num(rel), valid)
    w = (lengths if config.weight_by_length else np.ones_like(lengths)) * (valid.sum(axis=1) > 0)
    confidence = float(np.sum(w * share) / max(np.sum(w), 1e-300))
    sel = valid & ok[:, None]
    wd = np.broadcast_to(w[:, None], dev.shape)[sel]
    # The residual: deviation from circles about the common axis when given (a wrong
    # relative scale bends the paths off one axis), else from each trajectory's circle.
    dev_all = axis_dev if axis_line is not None else np.maximum(np.abs(dev), height)
    dv = np.minimum(dev_all[sel] / c, 10.0)
    residual = float(np.sqrt(np.sum(wd * dv**2) / max(np.sum(wd), 1e-300)))
    # Axis: plane normals averaged (signs aligned to the dominant one), weighted by the
    # trajectory lengths of the good fits; point: the centres' weighted mean.
    wk = np.where(ok, lengths * np.maximum(share, 1e-3), 0.0)
    if wk.sum() <= 0:
        return (confidence, nan3, nan3, residual) if return_residual else (confidence, nan3, nan3)
    M = np.einsum("m,mi,mj->ij", wk, normal, normal)
    axis = np.linalg.eigh(M)[1][:, 2]
    # Robust centre: weighted median in the plane orthogonal to the axis.
    proj = centre - np.outer(centre @ axis, axis)
    order = np.argsort(-wk)
    top = order[: max(3, int(0.5 * np.count_nonzero(wk > 0)))]
    point = np.median(proj[top], axis=0)
    if return_residual:
        return confidence, axis, point, residual
    return confidence, axis, point


def rigid_confidence(dist_1: float, dist_2: float, relative_motion: float) -> float:
    """The rigid confidence ``1 - Rel / min(dist1, dist2)`` (thesis eq. 9.15), in [0, 1].

    Args:
        dist_1, dist_2: distances travelled by the bodies (>= 0).
        relative_motion: the relative motion ``Rel(B1, B2)`` (>= 0).

    Raises:
        ValueError: on negative or non-finite values.
    """
    vals = np.array([dist_1, dist_2, relative_motion], dtype=float)
    if not np.all(np.isfinite(vals)) or np.any(vals < 0):
        raise ValueError(
            f"dist_1, dist_2, relative_motion: expected finite non-negative, got {vals}"
        )
    denom = min(dist_1, dist_2)
    if denom <= 0:
        return 1.0 if relative_motion <= 0 else 0.0
    return float(np.clip(1.0 - relative_motion / denom, 0.0, 1.0))


def merge_confidences(r: float, p: float, v: float) -> np.ndarray:
    """Merges the three confidences (thesis 9.2.4) into ``JOINT_TYPES`` order.

    Args:
        r, p, v: the rigid, prismatic and revolute confidences in [0, 1].

    Returns:
        (4,) ``[r, (1-r)p, (1-r)(1-p)v, (1-r)(1-p)(1-v)]``; it sums to 1.

    Raises:
        ValueError: if a value is outside [0, 1].
    """
    for name, x in (("r", r), ("p", p), ("v", v)):
        if not np.isfinite(x) or x < 0 or x > 1:
            raise ValueError(f"{name}: expected a confidence in [0, 1], got {x}")
    return np.array(
        [r, (1 - r) * p, (1 - r) * (1 - p) * v, (1 - r) * (1 - p) * (1 - v)], dtype=float
    )


# --------------------------------------------------------------------------------------
# The whole fit.
# --------------------------------------------------------------------------------------


def _rms_motion(R, t, points, quantile: float = 1.0) -> float:
    """Largest (or the ``quantile`` over frames) RMS displacement of ``points`` (M,3)."""
    good = np.all(np.isfinite(R), axis=(1, 2))
    pts = points[np.all(np.isfinite(points), axis=1)]
    if not np.any(good) or len(pts) == 0:
        return 0.0
    moved = np.einsum("tij,mj->tmi", R[good], pts) + t[good][:, None, :]
    d = np.sqrt(np.mean(np.sum((moved - pts[None]) ** 2, axis=2), axis=1))
    return float(np.quantile(d, quantile))


def _analyze(traj1, traj2, R1, t1, config, scale_known, shape_scale):
    """Confidences and joint parameters of ``B2`` relative to ``B1`` (poses given)."""
    num_t = traj1.shape[1]
    rel = np.einsum("tji,mtj->mti", R1, traj2 - t1[None, :, :])
    rel_ok = np.all(np.isfinite(rel[:, 0]), axis=1)
    rel = rel[rel_ok]
    R2r, t2r, inl = _register(rel, config, shape_scale)
    # The feature noise: per-axis RMS residual of B2' about its own rigid motion.
    pred = (
        np.einsum("tij,mj->tmi", np.nan_to_num(R2r), np.nan_to_num(rel[:, 0]))
        + np.nan_to_num(t2r)[:, None, :]
    )
    res = np.linalg.norm(np.swapaxes(np.nan_to_num(rel), 0, 1) - pred, axis=2)[inl]
    noise = float(np.sqrt(np.mean(res**2) / 3.0)) if res.size else 0.0
    # ... and the frame-to-frame jitter of the relative trajectories, which also holds
    # B1's pose noise (a rigid jitter of B2' that the residual above cannot see): robust
    # standard deviation of the second differences (smooth motion has almost none).
    noise = max(noise, _jitter(rel))
    pose_ok = np.all(np.isfinite(R1), axis=(1, 2)) & np.all(np.isfinite(R2r), axis=(1, 2))
    used = int(pose_ok.sum())
    if used < config.min_frames:
        return JointFit(
            ok=False,
            message=(
                f"only {used} frames have a pose of both bodies; at least "
                f"{config.min_frames} are needed"
            ),
        )
    rel = np.where(pose_ok[None, :, None], rel, np.nan)
    p1 = traj1[:, 0]
    p2 = rel[:, 0]
    dist1 = _rms_motion(R1, t1, p1)
    # dist(B2): B2's own motion in the input frame.
    R2, t2, _ = _register(traj2, config, shape_scale)
    dist2 = _rms_motion(R2, t2, traj2[:, 0])
    rel_motion = _rms_motion(R2r, t2r, p2)
    motion = np.array([dist1, dist2, rel_motion])
    extent = max(_extent(p1), _extent(traj2[:, 0]))
    threshold = config.min_motion_fraction * extent
    if scale_known:
        threshold = max(threshold, config.min_motion)
    Y = np.full((num_t, 4, 4), np.nan)
    Y[:, :3, :3] = R2r
    Y[:, :3, 3] = t2r
    Y[pose_ok, 3, :] = [0.0, 0.0, 0.0, 1.0]
    Y[~pose_ok] = np.nan
    if max(dist1, dist2, rel_motion) < threshold:
        return JointFit(
            ok=False,
            message=(
                f"no motion: neither body moved more than {threshold:.4g} (moved {dist1:.4g} "
                f"and {dist2:.4g}); nothing can be said about the joint"
            ),
            motion=motion,
            relative_poses=Y,
        )
    if rel_motion < threshold:
        conf = merge_confidences(1.0, 0.0, 0.0)
        return JointFit(
            ok=True,
            message=f"no relative motion (below {threshold:.4g}): rigid",
            type="rigid",
            confidences=conf,
            raw=np.array([1.0, 0.0, 0.0]),
            motion=motion,
            relative_poses=Y,
            residual=rel_motion / max(threshold, 1e-300),
            residuals=np.array([rel_motion / max(threshold, 1e-300), np.nan, np.nan]),
        )
    # Eq. 9.15, capped by the significance of the relative motion: a relative motion of
    # ``rigid_significance`` motion thresholds or more is real, whatever the global motion
    # (the ratio alone calls a 0.3 rad hinge on a body pushed 6 cm "80 % rigid").
    # The significance test uses the 90th percentile over frames and a threshold no lower
    # than what the registration noise alone displaces (about noise * sqrt(6 / M)).
    rel_typical = _rms_motion(R2r, t2r, p2, quantile=0.9)
    pose_noise = config.noise_sigmas * noise * np.sqrt(6.0 / max(len(p2), 1))
    tau = max(threshold, pose_noise)
    r = min(
        rigid_confidence(dist1, dist2, rel_motion),
        float(
            np.clip(
                (config.rigid_significance - rel_typical / tau) / (config.rigid_significance - 1.0),
                0.0,
                1.0,
            )
        ),
    )
    p, _, p_res = prismatic_confidence(rel, config=config, noise=noise, return_residual=True)
    omega = _rot_log(np.where(pose_ok[:, None, None], R2r, np.eye(3)))
    angles = np.linalg.norm(omega, axis=1)
    max_angle = float(angles[pose_ok].max())
    # The relative rotation, robust to single noisy frames, against a noise floor: the
    # rotation noise of a registration is about the point noise over sqrt(M) times the
    # body's radius of gyration.
    turned = float(np.quantile(angles[pose_ok], 0.9))
    centred = p2 - _nanmedian(p2, axis=0)
    gyration = float(np.sqrt(np.nanmean(np.sum(centred**2, axis=1))))
    angle_noise = noise * np.sqrt(3.0) / (np.sqrt(max(len(p2), 1)) * max(gyration, 1e-12))
    angle_floor = config.noise_sigmas * angle_noise
    if turned > max(config.max_prismatic_angle, angle_floor):
        p = 0.0
    c2 = _nanmedian(p2, axis=0)
    # The rotation axis of the relative poses: the principal direction of the rotation
    # vectors; a point on it by least squares on (I - R) p = t over all frames, moved to
    # the foot of B2's centroid.
    W = np.einsum("t,ti,tj->ij", angles[pose_ok], omega[pose_ok], omega[pose_ok])
    r_axis = np.linalg.eigh(W)[1][:, 2]
    A = (np.eye(3)[None] - R2r[pose_ok]).reshape(-1, 3)
    b = t2r[pose_ok].reshape(-1)
    p0 = np.linalg.lstsq(A, b, rcond=None)[0]
    r_point = p0 + ((c2 - p0) @ r_axis) * r_axis
    if turned >= max(config.min_revolute_angle, angle_floor):
        v, c_axis, c_point, v_res = revolute_confidence(
            rel, config=config, axis_line=(r_axis, r_point), noise=noise, return_residual=True
        )
    else:
        v, c_axis, c_point, v_res = 0.0, np.full(3, np.nan), np.full(3, np.nan), np.inf
    conf = merge_confidences(r, p, v)
    kind = JOINT_TYPES[int(np.argmax(conf))]
    axis = np.full(3, np.nan)
    point = np.full(3, np.nan)
    q = np.full(num_t, np.nan)
    message = ""
    if kind == "prismatic":
        # The relative translation direction (the relative poses average out noise).
        # The displacement of B2's centroid (a pose's translation part would carry the
        # rotation noise times the distance to the origin).
        T = np.einsum("tij,j->ti", R2r[pose_ok], c2) + t2r[pose_ok] - c2
        _, _, Vt = np.linalg.svd(T, full_matrices=False)
        axis = Vt[0]
        q[pose_ok] = T @ axis
        if abs(np.nanmin(q)) > abs(np.nanmax(q)):
            axis, q = -axis, -q
        message = f"prismatic (cylinder share {p:.3f})"
    elif kind == "revolute":
        axis, point = r_axis, r_point
        if np.all(np.isfinite(c_axis)) and axis @ c_axis < 0:
            c_axis = -c_axis
        q[pose_ok] = omega[pose_ok] @ axis
        if abs(np.nanmin(q)) > abs(np.nanmax(q)):
            axis, q, c_axis = -axis, -q, -c_axis
        if np.all(np.isfinite(c_point)):
            c_point = c_point + ((c2 - c_point) @ c_axis) * c_axis
        message = f"revolute (unit-circle share {v:.3f}, {np.rad2deg(max_angle):.1f} deg)"
    else:
        message = kind
    residuals = np.array([rel_motion / max(min(dist1, dist2), 1e-300), p_res, v_res])
    residuals[~np.isfinite(residuals)] = np.nan
    residual = float(residuals[JOINT_TYPES.index(kind)]) if kind != "disconnected" else np.inf
    finite_q = q[np.isfinite(q)]
    q_range = (
        np.array([finite_q.min(), finite_q.max()]) if finite_q.size else np.zeros(2, dtype=float)
    )
    return JointFit(
        ok=True,
        message=message,
        type=kind,
        confidences=conf,
        raw=np.array([r, p, v]),
        axis=axis,
        point=point,
        axis_circles=c_axis if kind == "revolute" else np.full(3, np.nan),
        point_circles=c_point if kind == "revolute" else np.full(3, np.nan),
        q=q,
        q_range=q_range,
        relative_poses=Y,
        motion=motion,
        residual=float(residual),
        residuals=residuals,
    )


def fit_joint(
    trajectories_1,
    trajectories_2,
    *,
    config: JointFittingConfig | None = None,
    scale_known: bool = True,
) -> JointFit:
    """The joint of body ``B2`` relative to body ``B1`` from their point trajectories.

    Args:
        trajectories_1: (M1, T, 3) points of ``B1`` (the reference/parent), NaN where
            missing; points not visible in frame 0 are ignored.
        trajectories_2: (M2, T, 3) points of ``B2`` (the child).
        config: the fitting parameters.
        scale_known: False for monocular reconstructions: each body has its own unknown
            scale; the relative scale ``k`` applied to ``B2`` is searched (section 9.3)
            and reported as ``relative_scale``.

    Returns:
        A :class:`JointFit`; ``ok=False`` with a reason for too few points, collinear
        points, too few frames with a pose, or no motion at all.

    Raises:
        ValueError: if an input is not (M, T, 3), holds infinities, or the two inputs
            have different numbers of frames.
    """
    config = config or JointFittingConfig()
    traj1 = _check_trajectories("trajectories_1", trajectories_1)
    traj2 = _check_trajectories("trajectories_2", trajectories_2)
    if traj1.shape[1] != traj2.shape[1]:
        raise ValueError(
            f"trajectories_2: expected {traj1.shape[1]} frames like trajectories_1, "
            f"got {traj2.shape[1]}"
        )
    if traj1.shape[1] < config.min_frames:
        return JointFit(
            ok=False,
            message=f"only {traj1.shape[1]} frames; at least {config.min_frames} are needed",
        )
    for name, tr in (("B1", traj1), ("B2", traj2)):
        problem = _shape_problem(tr[:, 0], config, name)
        if problem:
            return JointFit(ok=False, message=problem)
    shape_scale = max(_extent(traj1[:, 0]), _extent(traj2[:, 0]))
    R1, t1, _ = _register(traj1, config, shape_scale)
    if scale_known:
        return _analyze(traj1, traj2, R1, t1, config, True, shape_scale)
    ks = np.arange(config.scale_min, config.scale_max + 0.5 * config.scale_step, config.scale_step)
    fits = [_analyze(traj1, k * traj2, R1, t1, config, False, shape_scale) for k in ks]
    # The k that maximizes the confidence of one of the constraints (the unmerged rigid,
    # prismatic and revolute confidences: a merged one is lowered by the others'). Those
    # saturate, so among the k whose best constraint is the same and whose confidence is
    # within the tie window of the best, the one with the smallest residual of that model
    # wins, then the one nearest 1. The prismatic share is coarse and grows with k (longer
    # paths, wider cylinder, while B1's noise does not scale): it gets the wider window.
    scores = np.array([float(np.max(f.raw)) if f.ok else -1.0 for f in fits])
    models = np.array([int(np.argmax(f.raw)) for f in fits])
    best_model = int(models[int(np.argmax(scores))])
    window = config.scale_tie_prismatic if best_model == 1 else config.scale_tie
    near = np.flatnonzero((scores >= scores.max() - window) & (models == best_model))

    def key(i):
        res = fits[i].residuals[best_model]
        return (res if np.isfinite(res) else np.inf, abs(ks[i] - 1.0))

    order = sorted(near, key=key)
    best, best_k = fits[order[0]], float(ks[order[0]])
    return JointFit(
        **{
            **{f: getattr(best, f) for f in best.__dataclass_fields__},
            "relative_scale": best_k,
            "message": f"{best.message} (relative scale k = {best_k:.2f})",
        }
    )


def fit_joint_from_motions(
    motion_1: BodyMotion,
    motion_2: BodyMotion,
    *,
    config: JointFittingConfig | None = None,
    scale_known: bool | None = None,
) -> JointFit:
    """:func:`fit_joint` on two ``BodyMotion`` values (their points moved by their poses).

    Args:
        motion_1, motion_2: the reference body and the child body.
        config: the fitting parameters.
        scale_known: defaults to both bodies' ``scale_known``.

    Returns:
        A :class:`JointFit` (``ok=False`` when a body is not ok).

    Raises:
        ValueError: if an argument is not a ``BodyMotion`` or their frame counts differ.
    """
    for name, m in (("motion_1", motion_1), ("motion_2", motion_2)):
        if not isinstance(m, BodyMotion):
            raise ValueError(f"{name}: expected a BodyMotion, got {type(m).__name__}")
    for name, m in (("B1", motion_1), ("B2", motion_2)):
        if not m.ok:
            return JointFit(ok=False, message=f"{name} (body {m.body}) is not ok: {m.message}")
    if scale_known is None:
        scale_known = bool(motion_1.scale_known and motion_2.scale_known)
    return fit_joint(
        motion_1.trajectory(), motion_2.trajectory(), config=config, scale_known=scale_known
    )
