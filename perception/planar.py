"""The planar perceptual skill of thesis chapter 6: rigid bodies and joints in the image plane.

Pipeline (thesis 6.2.2 and 6.3):

1. **Constant-distance graph.** One vertex per feature tracked through the whole
   interaction (lost features are discarded before the graph is built, as in
   the thesis). An edge joins two features iff their image distance stays
   within ``distance_threshold_px`` of constant: ``max_t d_ij(t) - min_t d_ij(t)
   <= eps``. The thesis gives no number for chapter 6; the default is the
   chapter-7 relative-motion threshold eps_RM = 5 px (section 7.3.1), the same
   test on the same kind of data.
2. **Highly connected subgraphs** by recursive min-cut with the thesis's
   stopping rule (a split may not remove more than half of the edges),
   ``perception.clustering.cluster_affinity``; components with <= 3 features
   are dropped (``min_size = 4``).
3. **Joints between every pair of bodies.** The 2-D rigid motion of each body
   from the first frame is fitted (Kabsch), and the relative motion of body B
   in body A's frame is analysed:

   * *revolute*: features shared by the two clusters (connected in the graph
     to most members of both) lie on or near the joint (thesis 6.3), the
     thesis's evidence for a revolute joint. The relative motion must
     also have a fixed point: ``R_t c + p_t = c`` for all frames, solved by
     least squares (this also finds revolute joints when no feature happens
     to lie near the pivot, and rejects coincidental shared features). The
     joint point is the fitted fixed point; the shared features' mean
     first-frame position (the thesis's joint point) is the fallback, as it
     is less precise: with a small rotation, features far from the pivot
     also keep a constant distance to both bodies;
   * *prismatic*: the thesis's test: take the frames of minimal and maximal
     relative displacement, map A to A' by the rigid transform T, predict
     B^ = T B, and accept when B' - B^ is a pure translation (and, over all
     frames, the relative displacements lie on one line);
   * *disconnected* otherwise (e.g. the background).
4. **Kinematic model.** The joint pairs form a graph; its maximum spanning
   forest (by confidence) is the kinematic tree, rooted at the body that moved
   least in the image (the background when there is one). Separate trees
   hang from the root by "disconnected" joints. Each joint gets
   Denavit-Hartenberg parameters (standard convention).

Frames and units of the output: the model is in *image-plane coordinates*:
``x = u`` (pixels, right), ``y = v`` (pixels, down), ``z = 0`` for every point;
``frame = "camera"`` and ``scale_known = False`` (pixels, not metres). A
revolute axis is ``(0, 0, 1)`` (into the image; a positive angle turns +u
towards +v, i.e. clockwise on screen) through the joint point ``(u, v, 0)``;
a prismatic axis is ``(a_u, a_v, 0)``. Joint coordinates ``q`` are radians or
pixels relative to the first frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import networkx as nx
import numpy as np
from scipy.spatial.distance import pdist, squareform

from perception.clustering import ClusteringConfig, cluster_affinity
from perception.evidence import (
    DiscoveredBody,
    DiscoveredJoint,
    FeatureTracks,
    KinematicModel,
    Segmentation,
    as_frozen_array,
)

__all__ = [
    "DHParameters",
    "IncrementalPlanar",
    "PairRelation",
    "PlanarConfig",
    "PlanarResult",
    "analyze_planar",
    "constant_distance_graph",
    "denavit_hartenberg",
    "link_angle",
    "planar_relative_motion",
    "rigid_transform_2d",
    "segment_planar",
    "target_joint_displacement",
    "tracking_noise",
]


@dataclass(frozen=True, kw_only=True)
class PlanarConfig:
    """Parameters of the planar skill.

    Fields:
        distance_threshold_px: an edge needs ``max d - min d <= eps`` over the
            interaction, pixels (thesis 7.3.1: eps_RM = 5 px; ch. 6 gives none).
        min_cluster_size: clusters smaller than this are dropped (thesis: drop
            components with <= 3 features, so 4).
        stop_fraction: the min-cut recursion stops when a split would remove
            more than this share of the edges (thesis: one half).
        shared_fraction: a feature is shared by two clusters when it is
            connected to at least this share of the members of each.
        joint_tolerance_px, joint_tolerance_sigmas: a revolute (fixed point)
            or prismatic (pure translation) fit is accepted when its residual
            is below ``max(joint_tolerance_px, joint_tolerance_sigmas * sigma)``
            pixels, where sigma is the tracking noise measured from the
            bodies' own rigid fits (``tracking_noise``): 3 sigma of the data's
            noise, not a number tuned to one noise level.
        min_motion_px: relative motion below this is no evidence for a joint
            (the pair looks rigid), pixels.
        min_rotation_rad: a relative rotation below this (about 3 degrees) is
            too small to locate a revolute joint; its fixed point must also lie
            within twice the pair's size of the child.
        rigid_fraction: a cluster whose rigid motion explains fewer than this
            share of its members is split by sequential RANSAC on 2-D rigid
            motions (a refinement of ours; the thesis has none).
        seed: seed of the random generator of that RANSAC.
    """

    distance_threshold_px: float = 5.0
    min_cluster_size: int = 4
    stop_fraction: float = 0.5
    shared_fraction: float = 0.8
    joint_tolerance_px: float = 1.0
    joint_tolerance_sigmas: float = 3.0
    min_motion_px: float = 5.0
    min_rotation_rad: float = 0.05
    rigid_fraction: float = 0.8
    seed: int = 0

    def __post_init__(self):
        for name in ("distance_threshold_px", "joint_tolerance_px", "min_motion_px"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a positive number of pixels, got {value}")
        if int(self.min_cluster_size) < 1:
            raise ValueError(f"min_cluster_size: expected >= 1, got {self.min_cluster_size}")
        if not 0 < self.shared_fraction <= 1:
            raise ValueError(f"shared_fraction: expected in (0, 1], got {self.shared_fraction}")


@dataclass(frozen=True, kw_only=True)
class PairRelation:
    """What the relative motion of two bodies shows.

    Fields:
        a, b: body ids (a < b).
        type: one of "rigid", "prismatic", "revolute", "disconnected".
        confidences: (4,) in ``JOINT_TYPES`` order (rigid, prismatic, revolute,
            disconnected), merged as in thesis 9.2.4.
        motion_px: the largest displacement of b's features relative to a, pixels.
        revolute_residual_px: rms residual of the fixed-point fit, pixels
            (inf when the rotation is too small to locate a fixed point).
        prismatic_residual_px: residual of the pure-translation test, pixels.
        shared_rows: rows (into the tracks) of the features shared by both clusters.
        point: (2,) revolute joint point (u, v) in the first frame (NaN otherwise).
        axis: (2,) prismatic unit direction in the first frame (NaN otherwise).
        q: (T,) the joint coordinate per frame (radians for revolute, pixels for
            prismatic, zeros otherwise).
    """

    a: int
    b: int
    type: str
    confidences: np.ndarray
    motion_px: float
    revolute_residual_px: float
    prismatic_residual_px: float
    shared_rows: np.ndarray
    point: np.ndarray
    axis: np.ndarray
    q: np.ndarray


@dataclass(frozen=True, kw_only=True)
class DHParameters:
    """Standard Denavit-Hartenberg parameters of one joint (image-plane units).

    The row takes the frame on this joint's axis (z along the axis) to the
    frame on the next axis along the chain (the child body's first child
    joint, or a tool line through the child's centroid parallel to this axis).
    ``theta`` (radians) and ``d`` (pixels) are their values in the first frame;
    the joint variable adds ``q`` to ``theta`` (revolute) or ``d`` (prismatic).

    Fields:
        joint: index into ``KinematicModel.joints``.
        type: "revolute" or "prismatic".
        theta: rotation about z from the old x to the new x, radians.
        d: offset along z, pixels.
        a: length of the common normal, pixels.
        alpha: rotation about the new x from the old z to the new z, radians.
    """

    joint: int
    type: str
    theta: float
    d: float
    a: float
    alpha: float


@dataclass(frozen=True, kw_only=True)
class PlanarResult:
    """The planar skill's output.

    Fields:
        model: the kinematic model in image-plane coordinates (see module docstring).
        segmentation: features (ids of the input tracks) grouped into bodies.
        pairs: the relation found for every pair of bodies.
        dh: DH parameters of the revolute and prismatic joints of ``model``.
        adjacency: (N, N) bool constant-distance graph over ``rows``.
        rows: (N,) rows of the input tracks used (tracked in every frame).
    """

    model: KinematicModel
    segmentation: Segmentation
    pairs: tuple[PairRelation, ...]
    dh: tuple[DHParameters, ...]
    adjacency: np.ndarray
    rows: np.ndarray


# --------------------------------------------------------------------------- building blocks


def constant_distance_graph(uv: np.ndarray, *, threshold_px: float = 5.0) -> np.ndarray:
    """The constant-distance graph of thesis 6.2.2.

    Args:
        uv: (N, T, 2) image positions, pixels, finite (features tracked in every frame).
        threshold_px: largest allowed ``max_t d_ij(t) - min_t d_ij(t)``, pixels.

    Returns:
        (N, N) bool adjacency matrix, False on the diagonal.

    Raises:
        ValueError: if ``uv`` has the wrong shape or holds NaN.
    """
    uv = as_frozen_array("uv", uv, shape=(None, None, 2), finite=True)
    if threshold_px <= 0:
        raise ValueError(f"threshold_px: expected > 0, got {threshold_px}")
    n, T = uv.shape[:2]
    if n < 2:
        return np.zeros((n, n), dtype=bool)
    dmin = pdist(uv[:, 0])
    dmax = dmin.copy()
    for t in range(1, T):
        d = pdist(uv[:, t])
        np.minimum(dmin, d, out=dmin)
        np.maximum(dmax, d, out=dmax)
    A = squareform((dmax - dmin) <= threshold_px)
    np.fill_diagonal(A, False)
    return A


def rigid_transform_2d(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares 2-D rotation and translation with ``Q ~ R P + p`` (Kabsch).

    Args:
        P, Q: (M, 2) corresponding points, M >= 2.

    Returns:
        (R, p): a (2, 2) rotation (det +1) and a (2,) translation.

    Raises:
        ValueError: for mismatched shapes or fewer than 2 points.
    """
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    if P.shape != Q.shape or P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 2:
        raise ValueError(f"P, Q: expected two (M, 2) arrays with M >= 2, got {P.shape}, {Q.shape}")
    cp, cq = P.mean(axis=0), Q.mean(axis=0)
    H = (P - cp).T @ (Q - cq)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, cq - R @ cp


def _body_motion(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 2, 2) rotations and (T, 2) translations of a body from its first frame.

    Batched Kabsch over the frames: ``uv[:, t] ~ R[t] uv[:, 0] + p[t]``.
    """
    P = uv[:, 0]
    cp = P.mean(axis=0)
    cq = uv.mean(axis=0)  # (T, 2)
    H = np.einsum("mi,mtj->tij", P - cp, uv - cq[None])
    U, _, Vt = np.linalg.svd(H)
    V = np.transpose(Vt, (0, 2, 1))
    det = np.sign(np.linalg.det(V @ np.transpose(U, (0, 2, 1))))
    det[det == 0] = 1.0
    D = np.zeros_like(H)
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = det
    R = V @ D @ np.transpose(U, (0, 2, 1))
    p = cq - np.einsum("tij,j->ti", R, cp)
    return R, p


def _residual(pred: np.ndarray, uv: np.ndarray, rms: bool) -> np.ndarray:
    """Per feature: the largest (or, with ``rms``, the rms) residual over the frames."""
    norm = np.linalg.norm(pred - uv, axis=2)
    return np.sqrt(np.mean(norm**2, axis=1)) if rms else norm.max(axis=1)


def _rigid_inliers(
    uv: np.ndarray, threshold_px: float, passes: int = 2, *, rms: bool = False
) -> np.ndarray:
    """Bool mask of the features whose track a single 2-D rigid motion explains.

    Fits the body's motion, drops features whose largest residual over the
    frames exceeds ``threshold_px`` / 2 (a rigid-body feature's residual is
    the tracking noise), refits on the rest, ``passes`` times. With ``rms``
    the rms residual over the frames is compared instead of the largest: over
    hundreds of frames the largest residual of a rigid feature grows with the
    tails of the noise.
    """
    keep = np.ones(uv.shape[0], dtype=bool)
    for _ in range(passes):
        if keep.sum() < 3:
            break
        R, p = _body_motion(uv[keep])
        pred = np.einsum("tij,mj->mti", R, uv[:, 0]) + p[None]
        res = _residual(pred, uv, rms)
        new = res <= threshold_px / 2
        if new.sum() < 3 or np.array_equal(new, keep):
            keep = new if new.sum() >= 3 else keep
            break
        keep = new
    return keep


def _pair_motion(uv: np.ndarray, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame 2-D rigid motion from the first frame defined by features i and j."""
    d0 = uv[j, 0] - uv[i, 0]
    d = uv[j] - uv[i]  # (T, 2)
    ang = np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(d0[1], d0[0])
    c, s = np.cos(ang), np.sin(ang)
    R = np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)
    p = uv[i] - np.einsum("tij,j->ti", R, uv[i, 0])
    return R, p


def _split_rigid(
    uv: np.ndarray,
    threshold_px: float,
    min_size: int,
    rng: np.random.Generator,
    *,
    hypotheses: int = 200,
    score_px: float | None = None,
    rms: bool = False,
) -> list[np.ndarray]:
    """Splits features into groups that each move rigidly (sequential RANSAC).

    Each hypothesis is the per-frame rigid motion of a random pair of
    features at least 10 px apart, scored by the features whose largest
    residual over the frames is below ``score_px`` (default ``threshold_px`` / 2). The best
    hypothesis is refitted (Kabsch) on its inliers and grown over all
    remaining features with residuals below ``threshold_px`` / 2, and that
    group is removed, until no hypothesis has ``min_size`` inliers. ``rms``:
    residuals are rms over the frames instead of the largest.

    Returns:
        Index arrays into ``uv``, one per rigid group with >= ``min_size`` features.
    """
    score_px = threshold_px / 2 if score_px is None else score_px
    remaining = np.arange(uv.shape[0])
    groups: list[np.ndarray] = []
    while remaining.size >= min_size:
        sub = uv[remaining]
        n = sub.shape[0]
        best = None
        if n * (n - 1) // 2 <= hypotheses:  # Few features: try every pair.
            candidates = [(i, j) for i in range(n) for j in range(i + 1, n)]
        else:
            candidates = [tuple(rng.choice(n, size=2, replace=False)) for _ in range(hypotheses)]
        for i, j in candidates:
            if np.linalg.norm(sub[i, 0] - sub[j, 0]) < 10.0:
                continue
            R, p = _pair_motion(sub, int(i), int(j))
            pred = np.einsum("tij,mj->mti", R, sub[:, 0]) + p[None]
            inl = _residual(pred, sub, rms) <= score_px
            if best is None or inl.sum() > best.sum():
                best = inl
        if best is None or best.sum() < min_size:
            break
        # Refit on the inliers and grow the group over all remaining features.
        inl = best
        for _ in range(3):
            R, p = _body_motion(sub[inl])
            pred = np.einsum("tij,mj->mti", R, sub[:, 0]) + p[None]
            new = _residual(pred, sub, rms) <= threshold_px / 2
            if new.sum() < min_size or np.array_equal(new, inl):
                break
            inl = new
        idx = np.flatnonzero(inl)
        if idx.size < min_size:
            break
        groups.append(remaining[idx])
        remaining = np.delete(remaining, idx)
    return groups


def _angle(R: np.ndarray) -> np.ndarray:
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def planar_relative_motion(uv_a: np.ndarray, uv_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The motion of body b in the frame of body a, from the first frame.

    ``T_rel(t) = T_a(t)^-1 T_b(t)``, where ``T_x(t)`` maps body x's first-frame
    positions to frame t. A point of b at ``x`` in the first frame appears, in
    a's first-frame coordinates, at ``R[t] x + p[t]`` in frame t.

    Args:
        uv_a, uv_b: (Ma, T, 2) and (Mb, T, 2) finite tracks of the two bodies, pixels.

    Returns:
        (R, p): (T, 2, 2) rotations and (T, 2) translations (pixels).
    """
    Ra, pa = _body_motion(np.asarray(uv_a, dtype=float))
    Rb, pb = _body_motion(np.asarray(uv_b, dtype=float))
    return _relative(Ra, pa, Rb, pb)


def _relative(Ra, pa, Rb, pb) -> tuple[np.ndarray, np.ndarray]:
    RaT = np.transpose(Ra, (0, 2, 1))
    R = RaT @ Rb
    p = np.einsum("tij,tj->ti", RaT, pb - pa)
    return R, p


def _fixed_point(R: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares c with ``(I - R_t) c = p_t``; returns (c, rms residual in px)."""
    A = (np.eye(2)[None] - R).reshape(-1, 2)
    c, *_ = np.linalg.lstsq(A, p.reshape(-1), rcond=None)
    res = (A @ c - p.reshape(-1)).reshape(-1, 2)
    return c, float(np.sqrt(np.mean(np.sum(res**2, axis=1))))


def _merge_confidences(r: float, p: float, v: float) -> np.ndarray:
    """Thesis 9.2.4: rigid r, prismatic (1-r)p, revolute (1-r)(1-p)v, disconnected the rest."""
    return np.array(
        [r, (1 - r) * p, (1 - r) * (1 - p) * v, (1 - r) * (1 - p) * (1 - v)], dtype=float
    )


def _soft(residual: float, tolerance: float) -> float:
    """1 for a residual well below the tolerance, 0 well above, 1/2 at it."""
    if not np.isfinite(residual):
        return 0.0
    return float(1.0 / (1.0 + (residual / tolerance) ** 4))


def _pair_relation(
    a: int,
    b: int,
    uv_a: np.ndarray,
    uv_b: np.ndarray,
    shared_rows: np.ndarray,
    shared_uv0: np.ndarray,
    config: PlanarConfig,
    noise_px: float,
    motions: tuple | None = None,
) -> PairRelation:
    T = uv_a.shape[1]
    if motions is None:
        R, p = planar_relative_motion(uv_a, uv_b)
    else:
        R, p = _relative(*motions[0], *motions[1])
    x0 = uv_b[:, 0]
    moved = np.einsum("tij,mj->mti", R, x0) + p[None]  # b in a's frame, (Mb, T, 2)
    disp = np.linalg.norm(moved - x0[:, None], axis=2)
    motion = float(disp.max())
    theta = _angle(R)
    extent = float(np.sqrt(np.mean(np.sum((x0 - x0.mean(axis=0)) ** 2, axis=1))))

    # Revolute: a fixed point of the relative motion, if the rotation shows one.
    rot_px = float(np.abs(theta).max() * max(extent, 1.0))
    tol = max(config.joint_tolerance_px, config.joint_tolerance_sigmas * noise_px)
    both = np.vstack([uv_a[:, 0], x0])
    size = float(np.linalg.norm(both.max(axis=0) - both.min(axis=0)))
    c, rev_res = np.full(2, np.nan), np.inf
    if np.abs(theta).max() >= config.min_rotation_rad:
        c, rev_res = _fixed_point(R, p)
        if np.linalg.norm(c - x0.mean(axis=0)) > 2.0 * size:
            # A far fixed point is a translation in disguise, not a joint on the object.
            c, rev_res = np.full(2, np.nan), np.inf

    # Prismatic (thesis): frames of min and max relative displacement.
    mean_disp = disp.mean(axis=0)
    t1, t2 = int(np.argmin(mean_disp)), int(np.argmax(mean_disp))
    TA_R, TA_p = rigid_transform_2d(uv_a[:, t1], uv_a[:, t2])
    b_hat = uv_b[:, t1] @ TA_R.T + TA_p
    # B' - B^ is a pure translation when the rigid motion from B^ to B' does not turn;
    # its rotation, times the body's radius, is the residual in pixels (averaged over
    # the body's features by the fit, so it is not dominated by per-feature noise).
    R_hat, _ = rigid_transform_2d(b_hat, uv_b[:, t2])
    radius = float(np.linalg.norm(x0 - x0.mean(axis=0), axis=1).max())
    non_translation = float(abs(_angle(R_hat)) * radius)
    # Over all frames: the centroid of b moves along one line in a's frame, without turning.
    centroid = moved.mean(axis=0) - x0.mean(axis=0)  # (T, 2)
    if np.linalg.norm(centroid, axis=1).max() > 1e-9:
        _, _, Vt = np.linalg.svd(centroid, full_matrices=False)
        axis = Vt[0]
        perp = centroid - np.outer(centroid @ axis, axis)
        line_res = float(np.sqrt(np.mean(np.sum(perp**2, axis=1))))
    else:
        axis, line_res = np.array([1.0, 0.0]), 0.0
    pri_res = max(non_translation, line_res, rot_px)

    r = _soft(motion, config.min_motion_px)
    pr = _soft(pri_res, tol)
    v = _soft(rev_res, tol)
    if shared_rows.size and np.isfinite(rev_res):
        v = max(v, _soft(rev_res, 2.0 * tol))  # Shared features: the thesis's evidence.
    # A joint moves gradually: a relative motion that happens in one step (swapped or
    # jumping features that happen to cluster) fits any rigid model and is no evidence.
    if np.ptp(mean_disp) > 0 and np.abs(np.diff(mean_disp)).max() > 0.5 * np.ptp(mean_disp):
        pr = v = 0.0
    conf = _merge_confidences(r, pr, v)
    kind = ("rigid", "prismatic", "revolute", "disconnected")[int(np.argmax(conf))]

    point = np.full(2, np.nan)
    axis_out = np.full(2, np.nan)
    q = np.zeros(T)
    if kind == "revolute":
        # The least-squares fixed point; the shared features' mean (the thesis's joint
        # point) only when there is none: with a small rotation, features far from the
        # pivot stay at a constant distance too and bias the mean (measured: up to 19 px).
        point = c if np.all(np.isfinite(c)) else shared_uv0.mean(axis=0)
        q = np.unwrap(theta)
    elif kind == "prismatic":
        s = centroid @ axis
        if s[int(np.argmax(np.abs(s)))] < 0:  # Orient the axis along the larger motion.
            axis, s = -axis, -s
        axis_out = axis
        q = s
    return PairRelation(
        a=a,
        b=b,
        type=kind,
        confidences=conf,
        motion_px=motion,
        revolute_residual_px=rev_res,
        prismatic_residual_px=pri_res,
        shared_rows=shared_rows,
        point=point,
        axis=axis_out,
        q=q,
    )


# --------------------------------------------------------------------------- DH parameters


def _closest_points(o1, z1, o2, z2):
    """Feet of the common normal of two non-parallel lines."""
    w = o1 - o2
    b = z1 @ z2
    d, e = z1 @ w, z2 @ w
    den = 1.0 - b * b
    s = (b * e - d) / den
    u = (e - b * d) / den
    return o1 + s * z1, o2 + u * z2


def _dh_row(O, x, z, o_next, z_next):
    """One standard DH row from the frame (O, x, z) to the line (o_next, z_next).

    Returns ((theta, d, a, alpha), (O', x', z')).
    """
    z_next = z_next / np.linalg.norm(z_next)
    cross = np.cross(z, z_next)
    if np.linalg.norm(cross) < 1e-9:  # Parallel axes: common normal through O.
        w = o_next - O
        foot_next = O + (w - (w @ z) * z)
        foot = O
        n = foot_next - foot
        x_new = n / np.linalg.norm(n) if np.linalg.norm(n) > 1e-9 else x
    else:
        foot, foot_next = _closest_points(O, z, o_next, z_next)
        n = foot_next - foot
        x_new = n / np.linalg.norm(n) if np.linalg.norm(n) > 1e-9 else cross / np.linalg.norm(cross)
    d = float((foot - O) @ z)
    theta = float(np.arctan2(np.cross(x, x_new) @ z, x @ x_new))
    a = float((foot_next - foot) @ x_new)
    alpha = float(np.arctan2(np.cross(z, z_next) @ x_new, z @ z_next))
    return (theta, d, a, alpha), (foot_next, x_new, z_next)


def denavit_hartenberg(model: KinematicModel) -> tuple[DHParameters, ...]:
    """Standard DH parameters of the revolute and prismatic joints of a planar model.

    The joints are visited depth first from the root. A joint whose parent is
    reached through another joint starts from the frame that joint's row
    produced; a joint at the root starts from a frame on its own axis with
    x along the image u axis (or v, for an axis along u). A prismatic axis is
    taken through the child's centroid. See ``DHParameters``.

    Args:
        model: a model from ``analyze_planar`` (image-plane coordinates).

    Returns:
        One ``DHParameters`` per revolute/prismatic joint, in depth-first order.
    """
    joints = [(k, j) for k, j in enumerate(model.joints) if j.type in ("revolute", "prismatic")]
    by_parent: dict[int, list[int]] = {}
    for k, j in joints:
        by_parent.setdefault(j.parent, []).append(k)
    centroid = {b.id: b.points.mean(axis=0) for b in model.bodies if len(b.points)}

    def line(k):
        j = model.joints[k]
        origin = j.point if j.type == "revolute" else centroid.get(j.child, np.zeros(3))
        return np.asarray(origin, dtype=float), np.asarray(j.axis, dtype=float)

    frames: dict[int, tuple] = {}
    rows: list[DHParameters] = []
    parent_joint = {j.child: k for k, j in joints}
    order = []
    stack = [k for k, j in joints if j.parent not in parent_joint][::-1]
    while stack:
        k = stack.pop()
        order.append(k)
        stack.extend(by_parent.get(model.joints[k].child, [])[::-1])
    for k in order:
        j = model.joints[k]
        o, z = line(k)
        if k not in frames:
            ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            x = ref - (ref @ z) * z
            frames[k] = (o, x / np.linalg.norm(x), z)
        O, x, z = frames[k]
        children = by_parent.get(j.child, [])
        if children:
            nxt = [line(c) for c in children]
        else:
            nxt = [(centroid.get(j.child, o), z)]
        params = None
        for i, (o2, z2) in enumerate(nxt):
            row, frame = _dh_row(O, x, z, o2, z2)
            if i == 0:
                params = row
            if children:
                frames[children[i]] = frame
        theta, d, a, alpha = params
        rows.append(DHParameters(joint=k, type=j.type, theta=theta, d=d, a=a, alpha=alpha))
    return tuple(rows)


# --------------------------------------------------------------------------- the skill


def _empty_result(
    tracks: FeatureTracks, rows: np.ndarray, A: np.ndarray, message: str
) -> PlanarResult:
    seg = Segmentation(
        feature_ids=tracks.ids,
        labels=np.full(tracks.num_features, -1),
        num_bodies=0,
        ok=False,
        message=message,
    )
    model = KinematicModel(
        bodies=(), joints=(), root=-1, frame="camera", scale_known=False, ok=False, message=message
    )
    return PlanarResult(model=model, segmentation=seg, pairs=(), dh=(), adjacency=A, rows=rows)


def segment_planar(
    tracks: FeatureTracks,
    *,
    config: PlanarConfig = PlanarConfig(),  # noqa: B008
) -> tuple[Segmentation, np.ndarray, np.ndarray]:
    """Rigid bodies from the constant-distance graph (thesis 6.2.2).

    Args:
        tracks: the feature tracks of an interaction.
        config: the parameters.

    Returns:
        (segmentation, adjacency, rows): the segmentation over all features of
        ``tracks`` (-1 for lost and discarded ones), the (N, N) graph over the
        features tracked in every frame, and their rows in ``tracks``.
    """
    rows = np.flatnonzero(tracks.valid.all(axis=1))
    uv = tracks.uv[rows]
    labels_all = np.full(tracks.num_features, -1, dtype=np.int64)
    if rows.size < config.min_cluster_size:
        A = np.zeros((rows.size, rows.size), dtype=bool)
        seg = Segmentation(
            feature_ids=tracks.ids,
            labels=labels_all,
            num_bodies=0,
            ok=False,
            message=f"only {rows.size} features were tracked through the whole interaction",
        )
        return seg, A, rows
    A = constant_distance_graph(uv, threshold_px=config.distance_threshold_px)
    try:
        labels = cluster_affinity(
            A.astype(float),
            config=ClusteringConfig(
                min_size=int(config.min_cluster_size), stop_fraction=config.stop_fraction
            ),
        )
    except np.linalg.LinAlgError as e:  # A numerical failure is reported, not raised.
        seg = Segmentation(
            feature_ids=tracks.ids,
            labels=labels_all,
            num_bodies=0,
            ok=False,
            message=f"clustering failed: {e}",
        )
        return seg, A, rows
    labels_all[rows] = labels
    num = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    motion = np.linalg.norm(uv - uv[:, :1], axis=2).max(axis=1)
    no_motion = bool(num == 1 and motion.max() <= config.distance_threshold_px)
    seg = Segmentation(
        feature_ids=tracks.ids,
        labels=labels_all,
        num_bodies=num,
        no_relative_motion=num == 1,
        ok=num > 0,
        message=(
            "no motion observed"
            if no_motion
            else (f"{num} rigid bodies" if num else "no cluster of at least 4 features")
        ),
    )
    return seg, A, rows


def tracking_noise(uv: np.ndarray, members: list[np.ndarray]) -> float:
    """Per-coordinate tracking noise, pixels: the median over bodies of the rms
    residual of each body's 2-D rigid motion fit (corrected for the fit's 3
    degrees of freedom per frame)."""
    sigmas = []
    for m in members:
        if len(m) < 4:
            continue
        R, p = _body_motion(uv[m])
        pred = np.einsum("tij,mj->mti", R, uv[m, 0]) + p[None]
        res = (pred - uv[m])[:, 1:]  # frame 0 is the reference
        if res.size == 0:
            continue
        dof = max(2 * len(m) - 3, 1) / (2 * len(m))
        sigmas.append(float(np.sqrt(np.mean(res**2) / dof)))
    return float(np.median(sigmas)) if sigmas else 0.0


def _all_pairs(
    uv: np.ndarray,
    A: np.ndarray,
    members: list[np.ndarray],
    rows: np.ndarray,
    config: PlanarConfig,
) -> list[PairRelation]:
    """The relation of every pair of bodies (``members`` index ``uv`` and ``A``)."""
    noise_px = tracking_noise(uv, members)
    motions = [_body_motion(uv[m]) for m in members]
    # Shared features: connected to most members of two clusters.
    share = np.stack([A[:, m].mean(axis=1) for m in members], axis=1)  # (N, B)
    for k, m in enumerate(members):
        # A member's share of its own cluster excludes itself.
        share[m, k] = A[np.ix_(m, m)].sum(axis=1) / max(len(m) - 1, 1)
    pairs: list[PairRelation] = []
    for a in range(len(members)):
        for b in range(a + 1, len(members)):
            both = np.flatnonzero(
                (share[:, a] >= config.shared_fraction) & (share[:, b] >= config.shared_fraction)
            )
            pairs.append(
                _pair_relation(
                    a,
                    b,
                    uv[members[a]],
                    uv[members[b]],
                    rows[both],
                    uv[both, 0],
                    config,
                    noise_px,
                    (motions[a], motions[b]),
                )
            )
    return pairs


def analyze_planar(
    tracks: FeatureTracks,
    *,
    config: PlanarConfig = PlanarConfig(),  # noqa: B008
) -> PlanarResult:
    """Runs the planar skill: rigid bodies, joints and the kinematic model.

    Too little evidence (fewer than 2 frames, too few features tracked through
    the interaction) is reported with ``ok=False`` and a message, not raised.

    Args:
        tracks: the feature tracks of one interaction (image positions are used).
        config: the parameters (thesis values by default).

    Returns:
        The ``PlanarResult`` (see its fields and the module docstring for frames).

    Raises:
        ValueError: if ``tracks`` is not a ``FeatureTracks``.
    """
    if not isinstance(tracks, FeatureTracks):
        raise ValueError(f"tracks: expected FeatureTracks, got {type(tracks).__name__}")
    if tracks.num_frames < 2:
        return _empty_result(
            tracks, np.zeros(0, np.int64), np.zeros((0, 0), bool), "needs at least 2 frames"
        )
    seg, A, rows = segment_planar(tracks, config=config)
    if not seg.ok:
        return _empty_result(tracks, rows, A, seg.message)
    uv = tracks.uv[rows]
    labels = seg.labels[rows]
    members = [np.flatnonzero(labels == b) for b in range(seg.num_bodies)]
    # Each cluster is checked for rigidity: members whose track the cluster's rigid
    # motion does not explain are discarded, and a cluster that one rigid motion does
    # not explain (two bodies merged because they turned too little for the graph to
    # separate them) is split into rigid motions by sequential RANSAC; a piece of a
    # split needs twice the minimum cluster size, the leftovers are discarded.
    rng = np.random.default_rng(config.seed)
    checked = []
    for m in members:
        inliers = _rigid_inliers(uv[m], config.distance_threshold_px)
        if inliers.mean() >= config.rigid_fraction:
            checked.append(m[inliers])
        else:
            checked.extend(
                m[part]
                for part in _split_rigid(
                    uv[m], config.distance_threshold_px, 2 * config.min_cluster_size, rng
                )
            )
    members = [m for m in checked if len(m) >= config.min_cluster_size]
    if not members:
        return _empty_result(tracks, rows, A, "no rigid body with enough consistent features")
    members, pairs = _merge_rigid(uv, A, members, rows, config)
    return _planar_model(tracks, rows, uv, members, pairs, A, config, message=seg.message)


def _merge_rigid(uv, A, members, rows, config):
    """Merges bodies whose pairs show no relative motion and re-analyses the pairs.

    Pieces of one body (over-segmentation) show no relative motion: merge them and
    analyse the pairs again (thesis 9.2.4: pieces found rigidly connected are merged).
    Returns (members, pairs).
    """
    while True:
        pairs = _all_pairs(uv, A, members, rows, config)
        rigid = nx.Graph()
        rigid.add_nodes_from(range(len(members)))
        rigid.add_edges_from((pr.a, pr.b) for pr in pairs if pr.type == "rigid")
        groups = sorted((sorted(c) for c in nx.connected_components(rigid)), key=min)
        if len(groups) == len(members):
            return members, pairs
        members = [np.sort(np.concatenate([members[i] for i in g])) for g in groups]


def _planar_model(
    tracks: FeatureTracks,
    rows: np.ndarray,
    uv: np.ndarray,
    members: list[np.ndarray],
    pairs: list[PairRelation],
    A: np.ndarray,
    config: PlanarConfig,
    *,
    message: str,
) -> PlanarResult:
    """The kinematic model of ``members`` (rows into ``uv``) from their pair relations."""
    labels_all = np.full(tracks.num_features, -1, dtype=np.int64)
    for k, m in enumerate(members):
        labels_all[rows[m]] = k
    seg = Segmentation(
        feature_ids=tracks.ids,
        labels=labels_all,
        num_bodies=len(members),
        no_relative_motion=len(members) == 1,
        ok=True,
        message=message,
    )

    # Kinematic tree: maximum spanning forest of the joint pairs, rooted at the stillest body.
    motion = [float(np.linalg.norm(uv[m] - uv[m, :1], axis=2).mean()) for m in members]
    root = int(np.argmin(motion))
    G = nx.Graph()
    G.add_nodes_from(range(seg.num_bodies))
    for k, pr in enumerate(pairs):
        if pr.type in ("revolute", "prismatic"):
            # Prefer the thesis's evidence (shared features), then the better fit: a pair
            # two joints apart, one of which barely moved, also fits a joint, less well.
            res = pr.revolute_residual_px if pr.type == "revolute" else pr.prismatic_residual_px
            weight = 10.0 * (pr.shared_rows.size > 0) + 1.0 / (1.0 + res)
            G.add_edge(pr.a, pr.b, weight=weight, pair=k)
    forest = nx.maximum_spanning_tree(G, weight="weight")
    joints: list[DiscoveredJoint] = []
    for comp in sorted(nx.connected_components(forest), key=min):
        start = root if root in comp else min(comp, key=lambda i: motion[i])
        if start != root:
            joints.append(
                DiscoveredJoint(
                    parent=root,
                    child=start,
                    type="disconnected",
                    confidences=pairs[_pair_index(root, start, seg.num_bodies)].confidences,
                )
            )
        for parent, child in nx.bfs_edges(forest, start):
            pr = pairs[forest.edges[parent, child]["pair"]]
            joints.append(_joint_from_pair(pr, parent, child))

    bodies = tuple(
        DiscoveredBody(
            id=b,
            points=np.column_stack([uv[m, 0], np.zeros(len(m))]),
            feature_ids=tracks.ids[rows[m]],
            static=motion[b] <= config.distance_threshold_px,
        )
        for b, m in enumerate(members)
    )
    model = KinematicModel(
        bodies=bodies,
        joints=tuple(joints),
        root=root,
        frame="camera",
        scale_known=False,
        ok=True,
        message=f"{len(bodies)} bodies, "
        f"{sum(j.type in ('revolute', 'prismatic') for j in joints)} joints",
    )
    return PlanarResult(
        model=model,
        segmentation=seg,
        pairs=tuple(pairs),
        dh=denavit_hartenberg(model),
        adjacency=A,
        rows=rows,
    )


class IncrementalPlanar:
    """The planar skill built up push by push: the model grows with each interaction.

    :func:`analyze_planar` of the whole trial after each push clusters every
    feature again: a slightly different constant-distance graph gives another
    partition, and the perceived structure flickers between pushes (a link
    appears and disappears, a joint turns from R to P and back, a joint next
    to the base is lost). Here the evidence is cumulative and the bodies
    persist from push to push:

    * **Bodies persist.** The constant-distance graph of the whole
      trial is kept up to date with the new frames (the extremes of each
      pair's distance), and each body found so far is clustered again *on its
      own subgraph* (the thesis's recursive min-cut): a body that stayed
      highly connected stays one body. Features a clustering drops go to the
      piece whose rigid motion over the trial explains them (rms residual
      within half the distance threshold) or are dropped. A piece that one
      rigid motion does not explain is split by sequential RANSAC, as in
      :func:`analyze_planar`.
    * **Spurious splits are repaired.** Bodies that moved less than half of
      ``min_motion_px`` relative to each other over the whole trial are merged
      for good; bodies whose pair shows no joint evidence (``rigid``) are one
      body of the model, and stay apart in the kept bodies (so that a pair near
      the evidence bar does not flip between split and merged). Shed features
      (a body's far features leave its rigid motion first when a joint turns
      slowly) gather in a pool whose rigid pieces become bodies; a body that
      two rigid motions explain with a relative motion above ``min_motion_px``
      is split. A body of the model needs ``2 * min_cluster_size`` features.
    * **Joints** are fitted on each pair's relative motion over *all* frames
      so far: evidence accumulates, a joint that turned clearly once stays
      revolute, and a pair two joints apart that looked like a joint while
      only one of them moved is disconnected once the other one moves.
    * **Discovery order.** Joints are listed in the order they were first
      perceived (the relational state nests the first one deepest).

    Only features valid in every frame so far are used (as in the thesis: a
    lost feature stays lost).

    Args:
        config: the planar skill's parameters.
    """

    def __init__(self, *, config: PlanarConfig = PlanarConfig()):  # noqa: B008
        self.config = config
        self._frames = 0
        self._ids: np.ndarray | None = None
        self._groups: dict[int, np.ndarray] = {}  # body id -> rows of the tracks
        self._next = 0
        self._pool = np.zeros(0, dtype=np.int64)  # alive features of no body
        self._dmin: np.ndarray | None = None
        self._dmax: np.ndarray | None = None
        self._first_seen: dict[tuple, int] = {}
        self._calls = 0

    @property
    def groups(self) -> dict[int, np.ndarray]:
        """Persistent body id -> rows (into the tracks) of its features, so far."""
        return {k: v.copy() for k, v in self._groups.items()}

    def update(self, tracks: FeatureTracks) -> PlanarResult:
        """Adds the frames of ``tracks`` not seen yet and returns the model so far.

        Args:
            tracks: the tracks of the whole trial so far: the same features (ids,
                in the same order) as in the previous call, with more frames.

        Raises:
            ValueError: if ``tracks`` is not a ``FeatureTracks``, has other
                features than before or fewer frames.
        """
        if not isinstance(tracks, FeatureTracks):
            raise ValueError(f"tracks: expected FeatureTracks, got {type(tracks).__name__}")
        cfg = self.config
        T = tracks.num_frames
        n = tracks.num_features
        if self._ids is None:
            self._ids = tracks.ids.copy()
            self._dmin = np.full((n, n), np.inf)
            self._dmax = np.full((n, n), -np.inf)
        elif not np.array_equal(self._ids, tracks.ids):
            raise ValueError("tracks: expected the same features as in the previous call")
        if T < self._frames:
            raise ValueError(f"tracks: {T} frames, fewer than the {self._frames} already analysed")
        self._calls += 1
        alive = np.flatnonzero(tracks.valid.all(axis=1))
        empty = np.zeros((0, 0), bool)
        if T < 2:
            return _empty_result(tracks, alive, empty, "needs at least 2 frames")
        if alive.size < cfg.min_cluster_size:
            return _empty_result(tracks, alive, empty, f"only {alive.size} features tracked")
        # The constant-distance graph of the whole trial, extended by the new frames.
        sub = np.ix_(alive, alive)
        dmin, dmax = self._dmin[sub], self._dmax[sub]
        for t in range(max(self._frames - 1, 0), T):
            d = squareform(pdist(tracks.uv[alive, t]))
            np.minimum(dmin, d, out=dmin)
            np.maximum(dmax, d, out=dmax)
        self._dmin[sub], self._dmax[sub] = dmin, dmax
        self._frames = T
        if not self._groups:
            self._groups = {0: alive}
            self._next = 1
        A_all = np.zeros((n, n), dtype=bool)
        A_all[sub] = (dmax - dmin) <= cfg.distance_threshold_px
        np.fill_diagonal(A_all, False)
        self._split(tracks, alive, A_all)
        self._merge_still(tracks)
        # A body of the model needs twice the smallest cluster (as a piece of a split
        # does): the motion of a handful of features is too noisy for joint evidence.
        shown = {k: v for k, v in self._groups.items() if v.size >= 2 * cfg.min_cluster_size}
        if not shown:
            return _empty_result(tracks, alive, empty, "no rigid body with enough features")
        rows = np.sort(np.concatenate(list(shown.values())))
        uv = tracks.uv[rows]
        ids = sorted(shown)
        members = [np.searchsorted(rows, shown[k]) for k in ids]
        A = A_all[np.ix_(rows, rows)]
        # Bodies rigid to each other over the whole trial are one body in the model (a
        # spurious split, or a joint that has not moved enough yet); the bodies kept from
        # push to push stay apart, so that the model changes only when the evidence does.
        while True:
            pairs = _all_pairs(uv, A, members, rows, cfg)
            rigid = nx.Graph()
            rigid.add_nodes_from(range(len(members)))
            rigid.add_edges_from((pr.a, pr.b) for pr in pairs if pr.type == "rigid")
            comps = sorted((sorted(c) for c in nx.connected_components(rigid)), key=min)
            if len(comps) == len(members):
                break
            members = [np.sort(np.concatenate([members[i] for i in c])) for c in comps]
            ids = [ids[c[0]] for c in comps]
        result = _planar_model(tracks, rows, uv, members, pairs, A, cfg, message="incremental")
        return self._in_discovery_order(result, ids)

    def _split(self, tracks: FeatureTracks, alive: np.ndarray, A_all: np.ndarray) -> None:
        """Clusters every body on its own subgraph; keeps the rigid pieces."""
        cfg = self.config
        threshold = cfg.distance_threshold_px
        clustering = ClusteringConfig(
            min_size=int(cfg.min_cluster_size), stop_fraction=cfg.stop_fraction
        )
        rng = np.random.default_rng(cfg.seed)
        groups: dict[int, np.ndarray] = {}
        noise = tracking_noise(tracks.uv, [np.intersect1d(v, alive) for v in self._groups.values()])
        for gid in sorted(self._groups):
            g = np.intersect1d(self._groups[gid], alive)
            if g.size < cfg.min_cluster_size:
                continue
            try:
                labels = cluster_affinity(A_all[np.ix_(g, g)].astype(float), config=clustering)
            except np.linalg.LinAlgError:
                labels = np.zeros(g.size, dtype=np.int64)
            pieces = [g[labels == k] for k in range(int(labels.max()) + 1)] if labels.size else []
            pieces = [p for p in pieces if p.size >= cfg.min_cluster_size]
            if not pieces:
                continue
            uv = tracks.uv
            dropped = g[labels < 0]
            if dropped.size:  # To the piece whose rigid motion explains them best.
                res = []
                for piece in pieces:
                    R, p = _body_motion(uv[piece])
                    pred = np.einsum("tij,mj->mti", R, uv[dropped, 0]) + p[None]
                    res.append(_residual(pred, uv[dropped], rms=True))
                res = np.stack(res, axis=1)
                best = np.argmin(res, axis=1)
                ok = res[np.arange(dropped.size), best] <= threshold / 2
                pieces = [
                    np.sort(np.concatenate([piece, dropped[ok & (best == k)]]))
                    for k, piece in enumerate(pieces)
                ]
            checked = []
            for piece in pieces:
                # The features the piece's rigid motion does not explain may be a body
                # of their own that the graph did not separate (it turned too little
                # for most of its features' distances to change): their rigid pieces
                # are kept.
                inliers = _rigid_inliers(uv[piece], threshold, rms=True)
                if inliers.mean() >= cfg.rigid_fraction:
                    checked.append(piece[inliers])
                    rest = piece[~inliers]
                else:
                    rest = piece
                if rest.size >= 2 * cfg.min_cluster_size:
                    checked.extend(
                        rest[part]
                        for part in _split_rigid(
                            uv[rest], threshold, 2 * cfg.min_cluster_size, rng, rms=True
                        )
                    )
            checked = [c for c in checked if c.size >= cfg.min_cluster_size]
            checked = [part for c in checked for part in self._two_motions(uv, c, noise, rng)]
            checked = sorted(checked, key=len, reverse=True)
            for k, piece in enumerate(checked):
                if k == 0:
                    groups[gid] = piece
                else:
                    groups[self._next] = piece
                    self._next += 1
            kept = np.concatenate(checked) if checked else np.zeros(0, np.int64)
            self._pool = np.union1d(self._pool, np.setdiff1d(g, kept))
        # Features a body shed one or two at a time (a joint turning slowly moves its
        # far features off the body's rigid motion first) gather in a pool; once they
        # are enough, their rigid pieces are bodies of their own.
        self._pool = np.intersect1d(self._pool, alive)
        if self._pool.size >= 2 * cfg.min_cluster_size:
            parts = _split_rigid(
                tracks.uv[self._pool], threshold, 2 * cfg.min_cluster_size, rng, rms=True
            )
            for part in parts:
                groups[self._next] = self._pool[part]
                self._next += 1
            if parts:
                taken = np.concatenate([self._pool[q] for q in parts])
                self._pool = np.setdiff1d(self._pool, taken)
        self._groups = groups

    def _merge_still(self, tracks: FeatureTracks) -> None:
        """Merges for good the bodies that moved less than half of ``min_motion_px``
        relative to each other over the whole trial: pieces of one body that a noisy
        graph split (a body closer to the joint evidence bar stays apart and is merged
        in the model only, so that the kept bodies do not flip between pushes)."""
        ids = [k for k in sorted(self._groups) if self._groups[k].size >= 3]
        if len(ids) < 2:
            return
        motions = {k: _body_motion(tracks.uv[self._groups[k]]) for k in ids}
        parent = {k: k for k in ids}

        def find(k):
            while parent[k] != k:
                k = parent[k]
            return k

        for i, a in enumerate(ids):
            for b in ids[i + 1 :]:
                R, p = _relative(*motions[a], *motions[b])
                x0 = tracks.uv[self._groups[b], 0]
                moved = np.einsum("tij,mj->mti", R, x0) + p[None]
                still = np.linalg.norm(moved - x0[:, None], axis=2).max()
                if still < self.config.min_motion_px / 2:
                    ra, rb = find(a), find(b)
                    if ra != rb:
                        parent[max(ra, rb)] = min(ra, rb)
        merged: dict[int, list[np.ndarray]] = {}
        for k in sorted(self._groups):
            merged.setdefault(find(k) if k in parent else k, []).append(self._groups[k])
        self._groups = {k: np.sort(np.concatenate(v)) for k, v in merged.items()}

    def _two_motions(
        self, uv: np.ndarray, body: np.ndarray, noise_px: float, rng: np.random.Generator
    ) -> list[np.ndarray]:
        """``body`` split in two when two rigid motions explain it and differ.

        A joint that turned a little over many pushes changes few distances by
        more than the graph's threshold, and one rigid motion still explains
        the two links within half of it. Sequential RANSAC with the tracking
        noise's tolerance (rms residual within ``joint_tolerance_sigmas`` sigma,
        at least ``joint_tolerance_px``) finds the two motions; they are two
        bodies when each has ``2 * min_cluster_size`` features and their
        relative motion exceeds ``min_motion_px`` (the joint evidence bar).
        Features of neither go back to the larger piece.
        """
        cfg = self.config
        size = 2 * cfg.min_cluster_size
        if body.size < 2 * size:
            return [body]
        tol = max(cfg.joint_tolerance_px, cfg.joint_tolerance_sigmas * noise_px * np.sqrt(2.0))
        parts = _split_rigid(uv[body], 2.0 * tol, size, rng, hypotheses=100, rms=True)
        if len(parts) < 2:
            return [body]
        a, b = parts[0], parts[1]
        R, p = planar_relative_motion(uv[body[a]], uv[body[b]])
        x0 = uv[body[b], 0]
        moved = np.einsum("tij,mj->mti", R, x0) + p[None]
        if float(np.linalg.norm(moved - x0[:, None], axis=2).max()) <= cfg.min_motion_px:
            return [body]
        rest = np.setdiff1d(np.arange(body.size), np.concatenate([a, b]))
        return [body[np.sort(np.concatenate([a, rest]))], body[b]]

    def _in_discovery_order(self, result: PlanarResult, ids: list[int]) -> PlanarResult:
        """``result`` with its joints in the order their pairs were first perceived."""
        model = result.model
        keys = []
        for j in model.joints:
            key = (tuple(sorted((ids[j.parent], ids[j.child]))), j.type)
            self._first_seen.setdefault(key, self._calls)
            keys.append(self._first_seen[key])
        order = sorted(range(len(model.joints)), key=lambda k: (keys[k], k))
        model = replace(model, joints=tuple(model.joints[k] for k in order))
        return replace(result, model=model, dh=denavit_hartenberg(model))


def _pair_index(a: int, b: int, n: int) -> int:
    a, b = min(a, b), max(a, b)
    return a * n - a * (a + 1) // 2 + (b - a - 1)


def _joint_from_pair(pr: PairRelation, parent: int, child: int) -> DiscoveredJoint:
    """The joint of a pair, expressed with ``parent`` as the reference body."""
    sign = 1.0 if parent == pr.a else -1.0
    q = sign * pr.q
    if pr.type == "revolute":
        axis = np.array([0.0, 0.0, 1.0])
        point = np.append(pr.point, 0.0)
    else:
        axis = np.append(sign * pr.axis, 0.0)
        point = np.full(3, np.nan)
        # Seen from the other body, a slide along +axis is a slide along -axis; q keeps its sign.
        q = pr.q
    return DiscoveredJoint(
        parent=parent,
        child=child,
        type=pr.type,
        confidences=pr.confidences,
        axis=axis,
        point=point,
        q_range=np.array([q.min(), q.max()]),
        q=q,
    )


# --------------------------------------------------------------------------- manipulation


def link_angle(uv_a: np.ndarray, uv_b: np.ndarray) -> float:
    """The angle between the major axes of two links in one frame, radians in [0, pi/2].

    Each link's major axis is the principal direction of its features' image
    positions (PCA). Used for the thesis task "form a 90 degree angle between
    the two links" (section 6.4).

    Args:
        uv_a, uv_b: (M, 2) image positions of the two links' features, pixels.
    """

    def major(uv):
        uv = np.asarray(uv, dtype=float)
        if uv.ndim != 2 or uv.shape[1] != 2 or uv.shape[0] < 2:
            raise ValueError(f"uv: expected (M, 2) positions with M >= 2, got {uv.shape}")
        _, _, Vt = np.linalg.svd(uv - uv.mean(axis=0), full_matrices=False)
        return Vt[0]

    c = abs(float(major(uv_a) @ major(uv_b)))
    return float(np.arccos(np.clip(c, 0.0, 1.0)))


def target_joint_displacement(
    uv_parent: np.ndarray, uv_child: np.ndarray, *, target_angle: float = np.pi / 2
) -> float:
    """The child rotation about a revolute joint that makes the links' angle ``target_angle``.

    The smallest signed rotation (radians, the image-plane sign convention of
    the module) of the child's major axis that brings the (unsigned) angle
    between the two major axes to ``target_angle``. Re-evaluate it while
    pushing, from the newest frame, until it is close to 0 (thesis 6.3: "track
    and update the kinematic model until the desired configuration is attained").

    Args:
        uv_parent, uv_child: (M, 2) current image positions of the two links, pixels.
        target_angle: the wanted angle between the links, radians in [0, pi/2].

    Raises:
        ValueError: for a target outside [0, pi/2].
    """
    if not 0.0 <= target_angle <= np.pi / 2:
        raise ValueError(f"target_angle: expected radians in [0, pi/2], got {target_angle}")

    def direction(uv):
        uv = np.asarray(uv, dtype=float)
        _, _, Vt = np.linalg.svd(uv - uv.mean(axis=0), full_matrices=False)
        return float(np.arctan2(Vt[0, 1], Vt[0, 0]))

    a, b = direction(uv_parent), direction(uv_child)
    best = None
    for sign in (1.0, -1.0):
        for k in range(-2, 3):
            goal = a + sign * target_angle + k * np.pi
            delta = goal - b
            if best is None or abs(delta) < abs(best):
                best = delta
    return float(best)
