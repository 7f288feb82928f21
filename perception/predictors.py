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

import numpy as np
import scipy.spatial
import skimage.segmentation

from perception.eight_point import eight_point, sampson_inliers
from perception.evidence import FeatureTracks
from perception.jlinkage import JLinkageConfig, jlinkage

__all__ = [
    "color_segmentation",
    "common_frames",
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
