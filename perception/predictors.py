"""The six pairwise rigid-body predictors of thesis section 7.3.

Each predictor looks at one kind of evidence and returns an (N, N) symmetric
matrix of beliefs in [0, 1] that features i and j lie on the same rigid body;
the segmentation multiplies them (``w_ij = prod_k P_k(f_i, f_j)``). Every
predictor has the signature ``predictor(tracks, *, rng=None, **parameters)``
with the thesis's values as defaults, so a user can plug in another one or fix
parameters with ``functools.partial``.

Conventions of every predictor here:

* distances are image distances in pixels, at frames where *both* features
  are valid;
* the diagonal is 1 (a feature is on its own body);
* a pair with no usable evidence (no common valid frame, no image, a feature
  left out of the analysis) gets the predictor's *neutral* value, the one the
  thesis uses for "no decision": 1/2 for the relative motion, short distance,
  long distance, color and fundamental-matrix predictors, 1 for the
  triangulation predictor (no violation was observed). Never NaN.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.spatial
import skimage.segmentation

from perception.eight_point import eight_point, sampson_inliers
from perception.evidence import FeatureTracks
from perception.jlinkage import JLinkageConfig, jlinkage

__all__ = [
    "color_segmentation",
    "common_frames",
    "distance_3d",
    "rigid_motion_3d",
    "fundamental_matrix",
    "long_distance",
    "relative_motion",
    "short_distance",
    "triangulation",
]

#: Rows per vectorized block in the (rows, N, T) computations.
_BLOCK_ELEMENTS = 4_000_000


def _check_tracks(tracks: FeatureTracks) -> FeatureTracks:
    if not isinstance(tracks, FeatureTracks):
        raise ValueError(f"tracks: expected a FeatureTracks, got {type(tracks).__name__}")
    return tracks


def _finish(P: np.ndarray) -> np.ndarray:
    P = np.minimum(P, P.T)  # exactly symmetric
    np.fill_diagonal(P, 1.0)
    return P


def common_frames(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The first and last frame in which both features of each pair are valid.

    Args:
        valid: (N, T) bool validity of the tracks.

    Returns:
        ``(first, last)``: (N, N) int64 frame indices; -1 where a pair has no
        common valid frame.
    """
    valid = np.asarray(valid, dtype=bool)
    n, num_t = valid.shape
    first = np.full((n, n), -1, dtype=np.int64)
    last = np.full((n, n), -1, dtype=np.int64)
    rows = max(1, _BLOCK_ELEMENTS // max(1, n * num_t))
    for start in range(0, n, rows):
        both = valid[start : start + rows, None, :] & valid[None, :, :]
        anyv = both.any(axis=2)
        f = np.argmax(both, axis=2)
        lst = num_t - 1 - np.argmax(both[:, :, ::-1], axis=2)
        first[start : start + rows] = np.where(anyv, f, -1)
        last[start : start + rows] = np.where(anyv, lst, -1)
    return first, last


def _pair_distances(tracks: FeatureTracks, frames: np.ndarray) -> np.ndarray:
    """(N, N) distance of each pair at its frame (NaN where the frame is -1)."""
    n = tracks.num_features
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    f = np.maximum(frames, 0)
    d = np.linalg.norm(tracks.uv[i, f] - tracks.uv[j, f], axis=-1)
    return np.where(frames >= 0, d, np.nan)


def relative_motion(tracks: FeatureTracks, *, threshold_px: float = 5.0, rng=None) -> np.ndarray:
    """Relative Motion predictor (thesis 7.3.1).

    ``P = 1`` if ``max_t d_ij(t) - min_t d_ij(t) <= threshold_px`` over the
    frames where both features are valid, else 1/2.

    Args:
        tracks: the feature tracks.
        threshold_px: eps_RM, pixels (thesis: 5).
        rng: unused (the common predictor signature).

    Returns:
        (N, N) beliefs; 1/2 for pairs with no common valid frame.
    """
    tracks = _check_tracks(tracks)
    n, num_t = tracks.num_features, tracks.num_frames
    uv = np.where(tracks.valid[..., None], tracks.uv, np.nan).astype(np.float32)
    # Squared distances suffice for max and min (sqrt is monotone); only the
    # upper triangle (j >= i) is computed.
    hi = np.full((n, n), np.nan, dtype=np.float32)
    lo = np.full((n, n), np.nan, dtype=np.float32)
    rows = max(1, _BLOCK_ELEMENTS // max(1, n * num_t))
    for start in range(0, n, rows):
        stop = min(n, start + rows)
        diff = uv[start:stop, None, :, :] - uv[None, start:, :, :]
        d2 = diff[..., 0] ** 2
        d2 += diff[..., 1] ** 2
        hi[start:stop, start:] = np.fmax.reduce(d2, axis=2)
        lo[start:stop, start:] = np.fmin.reduce(d2, axis=2)
    spread = np.sqrt(hi) - np.sqrt(lo)
    spread = np.where(np.isnan(spread), spread.T, spread)  # mirror the lower triangle
    P = np.where(spread <= threshold_px, 1.0, 0.5)  # NaN (no common frame) -> 1/2
    return _finish(P)


def short_distance(tracks: FeatureTracks, *, threshold_px: float = 10.0, rng=None) -> np.ndarray:
    """Short Distance predictor (thesis 7.3.2).

    ``P = 1`` if ``d_ij(tau) <= threshold_px`` in the first or in the last
    frame tau where both features are valid, else 1/2.

    Args:
        tracks: the feature tracks.
        threshold_px: eps_SD, pixels (thesis: 10).
        rng: unused.

    Returns:
        (N, N) beliefs; 1/2 for pairs with no common valid frame.
    """
    tracks = _check_tracks(tracks)
    first, last = common_frames(tracks.valid)
    d_first = _pair_distances(tracks, first)
    d_last = _pair_distances(tracks, last)
    close = (d_first <= threshold_px) | (d_last <= threshold_px)
    return _finish(np.where(close, 1.0, 0.5))


def long_distance(
    tracks: FeatureTracks, *, near_px: float = 30.0, far_px: float = 160.0, rng=None
) -> np.ndarray:
    """Long Distance predictor (thesis 7.3.3).

    With d the distance in the first frame where both features are valid:
    ``P = 1/2`` if ``d <= near_px``, ``0`` if ``d >= far_px``, and linear in
    between: ``1/2 - (d - near_px) / (2 (far_px - near_px))``.

    Args:
        tracks: the feature tracks.
        near_px: eps_LD^min, pixels (thesis: 30).
        far_px: eps_LD^max, pixels (thesis: 160).
        rng: unused.

    Returns:
        (N, N) beliefs in [0, 1/2] (1 on the diagonal); 1/2 for pairs with
        no common valid frame.

    Raises:
        ValueError: if ``far_px <= near_px``.
    """
    tracks = _check_tracks(tracks)
    if not far_px > near_px:
        raise ValueError(f"far_px: expected > near_px = {near_px}, got {far_px}")
    first, _ = common_frames(tracks.valid)
    d = _pair_distances(tracks, first)
    P = 0.5 - (d - near_px) / (2.0 * (far_px - near_px))
    P = np.clip(P, 0.0, 0.5)
    return _finish(np.where(np.isnan(d), 0.5, P))


def _first_positions(tracks: FeatureTracks) -> tuple[np.ndarray, np.ndarray]:
    """Each feature's position in its first valid frame, and whether it has one."""
    has = tracks.valid.any(axis=1)
    f = np.argmax(tracks.valid, axis=1)
    return tracks.uv[np.arange(tracks.num_features), f], has


def color_segmentation(
    tracks: FeatureTracks,
    image: np.ndarray | None = None,
    *,
    scale: float = 100.0,
    sigma: float = 0.8,
    min_size: int = 20,
    min_regions: int = 2,
    max_regions: int = 4,
    samples: int = 64,
    rng=None,
) -> np.ndarray:
    """Color Segmentation predictor (thesis 7.3.4).

    The first image is segmented into color regions with the
    Felzenszwalb-Huttenlocher graph segmentation (``skimage.segmentation.felzenszwalb``
    with the thesis's k = ``scale`` = 100 and ``sigma`` = 0.8). For each pair,
    n = the number of region changes met along the straight segment between the
    two features' first positions, read at ``samples`` evenly spaced points.
    ``P = 1`` if ``n <= min_regions``, 1/2 if ``n >= max_regions``, and
    ``1 - (n - min_regions) / max_regions`` in between (thesis formula).

    Args:
        tracks: the feature tracks (their first valid positions are used).
        image: (height, width, 3) uint8 RGB first frame; ``tracks.first_image``
            if None.
        scale, sigma, min_size: Felzenszwalb parameters.
        min_regions, max_regions: eps_CS^min = 2 and eps_CS^max = 4.
        samples: points read along each segment (regions thinner than the
            segment length / ``samples`` may be skipped).
        rng: unused.

    Returns:
        (N, N) beliefs; all 1/2 off the diagonal when there is no image.

    Raises:
        ValueError: if the image does not have the tracks' image size.
    """
    tracks = _check_tracks(tracks)
    if image is None:
        image = tracks.first_image
    n = tracks.num_features
    if image is None:
        return _finish(np.full((n, n), 0.5))
    image = np.asarray(image)
    width, height = tracks.image_size
    if image.shape[:2] != (height, width):
        raise ValueError(
            f"image: expected shape ({height}, {width}, 3) for image_size "
            f"{tracks.image_size}, got {image.shape}"
        )
    regions = skimage.segmentation.felzenszwalb(
        image, scale=float(scale), sigma=float(sigma), min_size=int(min_size)
    )
    p, has = _first_positions(tracks)
    s = np.linspace(0.0, 1.0, int(samples), dtype=np.float32)
    flat_regions = regions.astype(np.int32).ravel()
    changes = np.zeros((n, n), dtype=np.int64)
    rows = max(1, _BLOCK_ELEMENTS // max(1, n * int(samples)))
    pu = np.where(has, p[:, 0], 0.0).astype(np.float32)
    pv = np.where(has, p[:, 1], 0.0).astype(np.float32)
    for start in range(0, n, rows):
        stop = min(n, start + rows)
        # Segments from the block's features to features start.. (upper triangle).
        u0, v0 = pu[start:stop, None, None], pv[start:stop, None, None]
        u = u0 + (pu[None, start:, None] - u0) * s
        v = v0 + (pv[None, start:, None] - v0) * s
        ui = np.clip(np.rint(u), 0, width - 1).astype(np.int32)
        vi = np.clip(np.rint(v), 0, height - 1).astype(np.int32)
        lab = flat_regions[vi * width + ui]
        changes[start:stop, start:] = np.count_nonzero(lab[..., 1:] != lab[..., :-1], axis=2)
    changes = np.maximum(changes, changes.T)
    P = 1.0 - (changes - min_regions) / float(max_regions)
    P = np.where(changes <= min_regions, 1.0, P)
    P = np.where(changes >= max_regions, 0.5, P)
    known = has[:, None] & has[None, :]
    return _finish(np.where(known, P, 0.5))


def triangulation(tracks: FeatureTracks, *, tolerance_px: float = 1.0, rng=None) -> np.ndarray:
    """Triangulation predictor (thesis 7.3.5).

    A Delaunay triangulation (scipy/Qhull) of the features valid in the first
    frame gives the neighbourhood relation. In every later frame, a triangle
    whose orientation has flipped means one of its vertices has crossed the
    opposite edge, i.e. Delaunay edges of the first frame now cross: the
    neighbourhood is violated. (Under continuous motion the first crossing of
    two triangulation edges always happens this way, a vertex passing through
    an edge of one of its own triangles, so flips find the crossings at
    O(triangles x frames) instead of testing all pairs of edges.) The three
    pairs of a flipped triangle get ``P = 0``; all others 1.

    A flip only counts when the triangle is clearly oriented both in the
    first frame and in the violating frame: its smallest height (twice the
    area over the longest edge) exceeds ``tolerance_px`` in both, so that
    pixel noise on near-degenerate slivers does not count as a crossing.

    Args:
        tracks: the feature tracks.
        tolerance_px: minimum triangle height for a flip to count, pixels.
        rng: unused.

    Returns:
        (N, N) beliefs in {0, 1}; 1 for pairs with no evidence (features not
        valid in the first frame, fewer than 3 such features).
    """
    tracks = _check_tracks(tracks)
    n = tracks.num_features
    P = np.ones((n, n))
    rows = np.flatnonzero(tracks.valid[:, 0])
    if rows.size < 3:
        return _finish(P)
    p0 = tracks.uv[rows, 0]
    try:
        tri = scipy.spatial.Delaunay(p0).simplices
    except scipy.spatial.QhullError:
        return _finish(P)  # all collinear: no triangulation
    idx = rows[tri]  # (nt, 3) feature rows
    pts = tracks.uv[idx]  # (nt, 3, T, 2)
    ok = tracks.valid[idx].all(axis=1)  # (nt, T)
    a, b, c = pts[:, 0], pts[:, 1], pts[:, 2]
    ab, ac, bc = b - a, c - a, c - b
    area2 = ab[..., 0] * ac[..., 1] - ab[..., 1] * ac[..., 0]  # twice the signed area
    longest = np.sqrt(np.maximum.reduce([(ab**2).sum(-1), (ac**2).sum(-1), (bc**2).sum(-1)]))
    with np.errstate(invalid="ignore", divide="ignore"):
        height = np.abs(area2) / longest
    clear = ok & (height > tolerance_px)
    flipped = clear & clear[:, :1] & (np.sign(area2) != np.sign(area2[:, :1]))
    bad = idx[flipped.any(axis=1)]
    for u, v in ((0, 1), (0, 2), (1, 2)):
        P[bad[:, u], bad[:, v]] = 0.0
        P[bad[:, v], bad[:, u]] = 0.0
    return _finish(P)


def _widest_frame_pair(tracks: FeatureTracks, *, quantile: float = 0.9) -> tuple[int, int]:
    """(tau1, tau2): the first frame and the frame that shows the most motion from it.

    tau2 maximizes the ``quantile`` of the features' displacements since tau1
    (a high quantile, so a moving part with a tenth of the features counts, but
    not the few worst outliers), among the frames where at least half of the
    features valid in tau1 are still valid. A trajectory that returns to its
    start (a push and release) would show nothing between first and last frame.
    """
    start = int(np.argmax(tracks.valid.any(axis=0)))
    alive = tracks.valid[:, start]
    both = tracks.valid & alive[:, None]
    enough = both.sum(axis=0) >= 0.5 * max(1, int(alive.sum()))
    disp = np.linalg.norm(tracks.uv - tracks.uv[:, start : start + 1], axis=2)
    disp = np.where(both, disp, np.nan)
    score = np.zeros(tracks.num_frames)
    cols = np.flatnonzero(enough & both.any(axis=0))
    if cols.size:
        score[cols] = np.nanquantile(disp[:, cols], quantile, axis=0)
    score[start] = -1.0
    return start, int(np.argmax(score))


def _agree_with_a_cluster_model(x1, x2, labels, moving, threshold_px) -> np.ndarray:
    """(n, n) True where both features fit one cluster's least-squares F.

    J-Linkage keeps merging only while some *sampled* hypothesis fits every
    point of both clusters; with noisy minimal samples none may, and one body
    comes out as several clusters. The thesis selects each cluster's final model
    by least squares; two moving features agree with the same motion model when
    both are inliers of one such model (clusters of at least 8 features).
    """
    n = labels.size
    members = [np.flatnonzero(labels == c) for c in np.unique(labels[moving])]
    members = [m for m in members if m.size >= 8]
    if not members:
        return np.zeros((n, n), dtype=bool)
    F = eight_point(np.stack([x1[m][:8] for m in members]), np.stack([x2[m][:8] for m in members]))
    for k, m in enumerate(members):  # least squares on all members
        F[k] = eight_point(x1[m], x2[m])
    inl = sampson_inliers(F, x1, x2, threshold_px) & moving[None, :]  # (C, n)
    inl_f = inl.astype(np.float32)
    return (inl_f.T @ inl_f) > 0


def fundamental_matrix(
    tracks: FeatureTracks,
    *,
    config: JLinkageConfig | None = None,
    frame_pairs: tuple[tuple[int, int], ...] | None = None,
    refit: bool = True,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Fundamental Matrix predictor (thesis 7.3.6): J-Linkage over 8-point hypotheses.

    For each frame pair (tau1, tau2), J-Linkage (:mod:`perception.jlinkage`)
    groups the features valid in both frames by the rigid motion between them.
    The features that did not move (by at most the inlier threshold) form one
    group of their own, the identity motion, before J-Linkage sees the others:
    static points fit a whole family of fundamental matrices and would
    otherwise absorb moving points.
    ``P = 1`` if the two features are in the same J-Linkage cluster in every
    frame pair where both took part (and in at least one), else 1/2.

    Args:
        tracks: the feature tracks.
        config: J-Linkage parameters (``JLinkageConfig()`` if None).
        frame_pairs: (tau1, tau2) frame index pairs; default: the first frame
            and the frame with the largest motion from it (the 90th percentile
            of the feature displacements), among the frames where at least half
            of the first frame's features are still valid.
        refit: also count two moving features as agreeing when both fit the
            least-squares F of one J-Linkage cluster (see
            ``_agree_with_a_cluster_model``); False: same cluster only.
        rng: random generator for the sampling (``default_rng(0)`` if None).

    Returns:
        (N, N) beliefs in {1/2, 1}; 1/2 for features never analysed.

    Raises:
        ValueError: if a frame index is out of range.
    """
    tracks = _check_tracks(tracks)
    rng = np.random.default_rng(0) if rng is None else rng
    cfg = JLinkageConfig() if config is None else config
    n, num_t = tracks.num_features, tracks.num_frames
    if frame_pairs is None:
        frame_pairs = (_widest_frame_pair(tracks),)
    same = np.ones((n, n), dtype=bool)
    seen = np.zeros((n, n), dtype=bool)
    for tau1, tau2 in frame_pairs:
        for name, tau in (("tau1", tau1), ("tau2", tau2)):
            if not 0 <= int(tau) < num_t:
                raise ValueError(f"frame_pairs: {name} = {tau} is not a frame in [0, {num_t})")
        if tau1 == tau2:
            continue
        rows = np.flatnonzero(tracks.valid[:, tau1] & tracks.valid[:, tau2])
        if rows.size < 8:
            continue
        x1, x2 = tracks.uv[rows, tau1], tracks.uv[rows, tau2]
        # Static features fit every skew-symmetric F (x^T [e]_x x = 0 for all e),
        # a 3-parameter family, so in J-Linkage they attract every moving point
        # whose motion happens to point at some e. The identity motion is
        # therefore a model of its own: features that moved at most the inlier
        # threshold form one group, J-Linkage groups the others.
        labels = np.zeros(rows.size, dtype=np.int64)
        moving = np.linalg.norm(x2 - x1, axis=1) > cfg.threshold_px
        block = np.zeros((rows.size, rows.size), dtype=bool)
        if np.count_nonzero(moving) >= 8:
            result = jlinkage(x1[moving], x2[moving], config=cfg, rng=rng)
            labels[moving] = result.labels + 1
            if refit:
                block = _agree_with_a_cluster_model(x1, x2, labels, moving, cfg.threshold_px)
        else:
            labels[moving] = np.arange(1, np.count_nonzero(moving) + 1)  # no model
        block |= labels[:, None] == labels[None, :]
        ix = np.ix_(rows, rows)
        same[ix] &= block
        seen[ix] = True
    P = np.where(same & seen, 1.0, 0.5)
    return _finish(P)


def distance_3d(
    tracks: FeatureTracks,
    *,
    threshold_m: float = 0.01,
    far_m: float = 0.03,
    quantile: float = 0.05,
    max_frames: int = 64,
    rng=None,
) -> np.ndarray:
    """Metric 3-D distance-constancy predictor (rgbd; an addition to the thesis's six).

    The 3-D distance between two points of one rigid body is constant, whatever
    the perspective: this is the relative-motion predictor (thesis 7.3.1) on
    the depth camera's metric points (``tracks.xyz``) instead of image
    distances. With s the robust spread of the pair's 3-D distance over the
    frames where both points are known (its ``1 - quantile`` minus its
    ``quantile`` quantile, so that a few frames of bad depth at an occlusion
    edge do not count), ``P = 1`` if ``s <= threshold_m``, ``P = 0`` if
    ``s >= far_m`` (no rigid body stretches by that much) and linear in between.

    The spread is read on at most ``max_frames`` frames spread evenly over the
    interaction (the motion is smooth at the camera rate), which keeps the
    (N, N, frames) work bounded.

    Args:
        tracks: the feature tracks; ``tracks.xyz`` (N, T, 3) metres in the
            camera frame (a static camera), NaN where the depth is unknown.
        threshold_m: spread up to which a pair is believed rigid, metres.
        far_m: spread from which a pair is believed not rigid, metres.
        quantile: the robust spread's lower quantile, in [0, 0.5).
        max_frames: at most this many frames are read (>= 2).
        rng: unused (the common predictor signature).

    Returns:
        (N, N) beliefs in [0, 1]; 1/2 for every pair when ``tracks.xyz`` is
        None, and for pairs with fewer than 2 frames where both points are
        known.

    Raises:
        ValueError: if ``far_m <= threshold_m``, ``threshold_m < 0``,
            ``quantile`` is outside [0, 0.5) or ``max_frames < 2``.
    """
    tracks = _check_tracks(tracks)
    if not (np.isfinite(threshold_m) and threshold_m >= 0):
        raise ValueError(f"threshold_m: expected a finite value >= 0, got {threshold_m}")
    if not far_m > threshold_m:
        raise ValueError(f"far_m: expected > threshold_m = {threshold_m}, got {far_m}")
    if not 0.0 <= quantile < 0.5:
        raise ValueError(f"quantile: expected a value in [0, 0.5), got {quantile}")
    if int(max_frames) < 2:
        raise ValueError(f"max_frames: expected >= 2, got {max_frames}")
    n = tracks.num_features
    if tracks.xyz is None:
        return _finish(np.full((n, n), 0.5))
    known = tracks.valid & np.all(np.isfinite(tracks.xyz), axis=2)
    frames = np.flatnonzero(known.any(axis=0))
    if frames.size > int(max_frames):
        frames = frames[np.round(np.linspace(0, frames.size - 1, int(max_frames))).astype(int)]
    xyz = np.where(known[:, frames, None], tracks.xyz[:, frames], np.nan).astype(np.float32)
    spread = np.full((n, n), np.nan, dtype=np.float32)
    rows = max(1, _BLOCK_ELEMENTS // max(1, 3 * n * frames.size))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pairs -> NaN
        for start in range(0, n, rows):
            stop = min(n, start + rows)
            d = np.linalg.norm(xyz[start:stop, None] - xyz[None, :], axis=-1)
            lo, hi = np.nanquantile(d, [quantile, 1.0 - quantile], axis=2)
            count = np.count_nonzero(np.isfinite(d), axis=2)
            spread[start:stop] = np.where(count >= 2, hi - lo, np.nan)
    P = 1.0 - (spread - threshold_m) / (far_m - threshold_m)
    P = np.clip(P, 0.0, 1.0)
    return _finish(np.where(np.isnan(spread), 0.5, P))


def _kabsch(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched least-squares rigid transforms ``Q ~ R P + t`` of (..., m, 3) point sets."""
    p0 = P.mean(axis=-2, keepdims=True)
    q0 = Q.mean(axis=-2, keepdims=True)
    H = np.swapaxes(P - p0, -1, -2) @ (Q - q0)
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape, dtype=H.dtype)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    R = V @ D @ np.swapaxes(U, -1, -2)
    t = q0[..., 0, :] - (R @ p0[..., 0, :, None])[..., 0]
    return R, t


def _rigid_inliers(R, t, frame_ok, x0, xk, kn, threshold_m) -> np.ndarray:
    """(h, n0) features that every hypothesis's transforms carry within the threshold.

    ``R`` (h, K, 3, 3), ``t`` (h, K, 3): per-frame transforms; ``frame_ok``
    (h, K): frames where the hypothesis is defined; ``x0`` (n0, 3) reference
    points; ``xk`` (K, n0, 3) points in the compared frames; ``kn`` (K, n0)
    where they are known. A feature is an inlier when it is known in at least
    one defined frame and within ``threshold_m`` in all of them.
    """
    h, n0 = R.shape[0], x0.shape[0]
    num_k = xk.shape[0]
    inlier = np.zeros((h, n0), dtype=bool)
    chunk = max(1, _BLOCK_ELEMENTS // max(1, 3 * n0 * num_k))
    for s in range(0, h, chunk):
        e = min(h, s + chunk)
        pred = np.einsum("hkij,nj->hkni", R[s:e], x0) + t[s:e, :, None, :]  # (c, K, n0, 3)
        res2 = ((pred - xk[None]) ** 2).sum(axis=-1)  # (c, K, n0)
        used = frame_ok[s:e, :, None] & kn[None]
        bad = used & (res2 > threshold_m**2)
        inlier[s:e] = used.any(axis=1) & ~bad.any(axis=1)
    return inlier


def _weighted_kabsch(x0, xk, w, min_points):
    """Least-squares transforms of each hypothesis's inliers, per compared frame.

    ``x0`` (n0, 3), ``xk`` (K, n0, 3), ``w`` (h, K, n0) bool: the points used.
    Returns ``R`` (h, K, 3, 3), ``t`` (h, K, 3) and ``ok`` (h, K): frames with at
    least ``min_points`` points.
    """
    wf = w.astype(np.float64)
    cnt = wf.sum(axis=2)  # (h, K)
    ok = cnt >= min_points
    safe = np.maximum(cnt, 1.0)[..., None]
    c0 = np.einsum("hkn,ni->hki", wf, x0) / safe  # (h, K, 3)
    ck = np.einsum("hkn,kni->hki", wf, xk) / safe
    # Cross-covariance sum_n w (x0 - c0)(xk - ck)^T = sum_n w x0 xk^T - cnt c0 ck^T.
    S = np.einsum("hkn,ni,knj->hkij", wf, x0, xk) - cnt[..., None, None] * (
        c0[..., :, None] * ck[..., None, :]
    )
    U, _, Vt = np.linalg.svd(S)
    V = np.swapaxes(Vt, -1, -2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))
    D = np.zeros(S.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    R = V @ D @ np.swapaxes(U, -1, -2)
    t = ck - (R @ c0[..., None])[..., 0]
    return R, t, ok


def rigid_motion_3d(
    tracks: FeatureTracks,
    *,
    threshold_m: float = 0.01,
    hypotheses: int = 2000,
    sample_size: int = 4,
    neighbours: int = 12,
    num_frames: int = 10,
    refits: int = 1,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Metric 3-D rigid-motion predictor (rgbd; an addition to the thesis's six).

    The fundamental-matrix predictor (thesis 7.3.6) on metric points: with
    depth, the motion of a rigid body between two frames is a rigid transform
    that three points already fix, so hypotheses are exact and no point fits
    the motion of a body it is not on (static points included, unlike a
    fundamental matrix). ``hypotheses`` minimal samples of ``sample_size``
    features are drawn with the thesis's neighbour bias (a random feature and
    ``sample_size - 1`` of its ``neighbours`` nearest in 3-D); each sample's
    least-squares (Kabsch) transform from the reference frame (the first frame
    with depth) to each of ``num_frames`` frames spread evenly over the
    interaction is fitted, and a feature is an *inlier* of the hypothesis when
    the transform carries its reference point within ``threshold_m`` of its
    point in every one of those frames where it is known. As in J-Linkage, a
    feature's preference set is the set of hypotheses it is an inlier of, and
    the belief is the Jaccard similarity of the two preference sets: 1 when
    two features follow exactly the same motions, 0 when they never move
    together, in between for features near a joint axis (which fit both
    bodies' motions). Unlike the distance constancy of two points, which
    only sees motion along the line joining them, a whole-body motion model
    separates a door's points from its frame's as soon as the door turns by
    more than the threshold at those points.

    Args:
        tracks: the feature tracks; ``tracks.xyz`` (N, T, 3) metres in the
            camera frame (a static camera), NaN where the depth is unknown.
        threshold_m: inlier distance, metres.
        hypotheses: number of minimal samples.
        sample_size: features per sample (>= 3).
        neighbours: the other sample features are drawn among this many
            nearest neighbours (3-D, reference frame) of the first.
        num_frames: frames compared with the reference frame (>= 1).
        refits: times each hypothesis is refitted on all its inliers and its
            inliers recounted (locally optimized RANSAC, Chum et al. 2003);
            0: minimal samples only.
        rng: random generator for the sampling (``default_rng(0)`` if None).

    Returns:
        (N, N) beliefs in [0, 1]; 1/2 for every pair when ``tracks.xyz`` is
        None or fewer than ``sample_size`` features have depth in the
        reference frame, and for pairs with a feature without depth there.

    Raises:
        ValueError: if a parameter is out of range.
    """
    tracks = _check_tracks(tracks)
    if not (np.isfinite(threshold_m) and threshold_m > 0):
        raise ValueError(f"threshold_m: expected a finite value > 0, got {threshold_m}")
    if int(hypotheses) < 1:
        raise ValueError(f"hypotheses: expected >= 1, got {hypotheses}")
    if int(sample_size) < 3:
        raise ValueError(f"sample_size: expected >= 3, got {sample_size}")
    if int(neighbours) < int(sample_size) - 1:
        raise ValueError(f"neighbours: expected >= sample_size - 1, got {neighbours}")
    if int(num_frames) < 1:
        raise ValueError(f"num_frames: expected >= 1, got {num_frames}")
    if int(refits) < 0:
        raise ValueError(f"refits: expected >= 0, got {refits}")
    rng = np.random.default_rng(0) if rng is None else rng
    n = tracks.num_features
    neutral = _finish(np.full((n, n), 0.5))
    if tracks.xyz is None:
        return neutral
    known = tracks.valid & np.all(np.isfinite(tracks.xyz), axis=2)
    frames = np.flatnonzero(known.any(axis=0))
    if frames.size < 2:
        return neutral
    ref = int(frames[0])
    rows = np.flatnonzero(known[:, ref])
    m = int(sample_size)
    if rows.size < m:
        return neutral
    later = frames[1:]
    pick = np.round(np.linspace(0, later.size - 1, min(int(num_frames), later.size)))
    later = np.unique(later[pick.astype(np.int64)])
    x0 = tracks.xyz[rows, ref].astype(np.float64)  # (n0, 3)
    xk = np.where(known[rows][:, later, None], tracks.xyz[rows][:, later], np.nan)  # (n0, K, 3)
    kn = known[rows][:, later]  # (n0, K)
    # Neighbour-biased minimal samples (rows of x0).
    k_nn = min(int(neighbours), rows.size - 1)
    _, nn = scipy.spatial.cKDTree(x0).query(x0, k=k_nn + 1)
    nn = nn[:, 1:]
    h = int(hypotheses)
    first = rng.integers(0, rows.size, size=h)
    others = np.argsort(rng.random((h, k_nn)), axis=1)[:, : m - 1]
    sample = np.concatenate([first[:, None], nn[first[:, None], others]], axis=1)  # (h, m)
    P = x0[sample]  # (h, m, 3)
    sample_known = kn[sample].all(axis=1)  # (h, K)
    Q = np.nan_to_num(np.swapaxes(xk[sample], 1, 2))  # (h, K, m, 3)
    R, t = _kabsch(np.broadcast_to(P[:, None], Q.shape), Q)  # (h, K, 3, 3), (h, K, 3)
    xk0 = np.nan_to_num(xk).transpose(1, 0, 2)  # (K, n0, 3)
    frame_ok = sample_known
    for step in range(int(refits) + 1):
        inlier = _rigid_inliers(R, t, frame_ok, x0, xk0, kn.T, threshold_m)
        if step == int(refits):
            break
        # Locally optimized: refit each hypothesis on all its inliers (a few
        # close sample points extrapolate their motion poorly to the far side
        # of a large body), then recount.
        # Frames where the inliers no longer define a motion keep the sample's.
        w = inlier[:, None, :] & kn.T[None]  # (h, K, n0)
        R1, t1, ok1 = _weighted_kabsch(x0, xk0, w, m)
        R = np.where(ok1[..., None, None], R1, R)
        t = np.where(ok1[..., None], t1, t)
    inl = inlier.astype(np.float32)
    inter = inl.T @ inl
    count = inl.sum(axis=0)
    union = count[:, None] + count[None, :] - inter
    J = np.where(union > 0, inter / np.maximum(union, 1.0), 0.0)
    out = np.full((n, n), 0.5)
    out[np.ix_(rows, rows)] = J
    return _finish(out)
