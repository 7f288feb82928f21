"""J-Linkage multi-model fitting of fundamental matrices (thesis 7.3.6; Toldo & Fusiello 2008).

A data point is one feature seen in two frames ``tau1`` and ``tau2``; a model
is the fundamental matrix of one rigid motion between them. J-Linkage:

1. draws ``num_hypotheses`` minimal samples of 8 features; the first feature
   of a sample is uniform, the other seven are drawn without replacement with
   ``P(j | i) ~ exp(-|x_j - x_i|^2 / sigma^2)`` (neighbours are likelier to be on
   the same body);
2. fits one F per sample with the normalized 8-point algorithm
   (:mod:`perception.eight_point`);
3. builds the preference matrix: feature i prefers hypothesis m when its
   Sampson distance to it is at most ``threshold_px``;
4. clusters agglomeratively: every feature starts as its own cluster with its
   preference set; the two clusters with the smallest Jaccard distance of
   their preference sets merge, the merged set being the *intersection*;
   merging continues while the smallest distance is below 1 (the sets still
   overlap). Each final cluster therefore has at least one hypothesis that all
   its features agree with.

Speed: sampling is vectorized with one ``searchsorted`` over the flattened
per-row cumulative distributions; the preference matrix comes from the GEMM
formulation of the Sampson test; the initial pairwise intersections are one
float32 GEMM of the preference matrix with itself (chunked over hypotheses);
during the merges, preference sets are bit-packed and intersected with
``numpy.bitwise_count``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.eight_point import eight_point, sampson_inliers

__all__ = [
    "JLinkageConfig",
    "JLinkageResult",
    "jlinkage",
    "jlinkage_cluster",
    "preference_matrix",
    "sample_minimal_sets",
]

#: The size of a minimal sample for a fundamental matrix.
SAMPLE_SIZE = 8


@dataclass(frozen=True, kw_only=True)
class JLinkageConfig:
    """Parameters of J-Linkage.

    Fields:
        num_hypotheses: minimal samples drawn. The thesis used about 500,000
            for 500 features; neighbour-biased sampling makes far fewer enough
            (see ``benchmarks/segmentation.py`` for both), so the default is 5000.
        threshold_px: a feature is in a hypothesis' consensus set when its
            Sampson distance is at most this many pixels (the thesis does not
            give its value). A cluster needs one hypothesis that fits *all* its
            features, and hypotheses from 8 noisy points are themselves off, so
            the threshold must be well above the tracking noise: with 0.5 px
            noise, 1.5 px splits a body into several clusters, 2-3 px keeps it.
        sigma_px: the neighbourhood scale of the sampling distribution,
            pixels (the thesis: "chosen heuristically").
        chunk: hypotheses per vectorized block.
    """

    num_hypotheses: int = 5000
    threshold_px: float = 2.5
    sigma_px: float = 40.0
    chunk: int = 4096

    def __post_init__(self):
        if int(self.num_hypotheses) < 1:
            raise ValueError(f"num_hypotheses: expected >= 1, got {self.num_hypotheses}")
        for name in ("threshold_px", "sigma_px"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a positive number of pixels, got {value}")
        if int(self.chunk) < 1:
            raise ValueError(f"chunk: expected >= 1, got {self.chunk}")


@dataclass(frozen=True, kw_only=True)
class JLinkageResult:
    """The outcome of J-Linkage.

    Fields:
        labels: (N,) int64 cluster index per feature, 0..num_clusters-1, largest
            cluster first (singletons are clusters too).
        num_clusters: how many clusters.
        preference: (N, M) bool preference matrix.
        samples: (M, 8) int64 feature indices of each minimal sample.
    """

    labels: np.ndarray
    num_clusters: int
    preference: np.ndarray
    samples: np.ndarray


def _check_views(x1, x2):
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    if x1.ndim != 2 or x1.shape[1] != 2:
        raise ValueError(f"x1: expected shape (N, 2), got {x1.shape}")
    if x2.shape != x1.shape:
        raise ValueError(f"x2: expected the shape of x1 {x1.shape}, got {x2.shape}")
    if not (np.all(np.isfinite(x1)) and np.all(np.isfinite(x2))):
        raise ValueError("x1, x2: expected finite pixel positions, got NaN or infinity")
    return x1, x2


def sample_minimal_sets(
    x: np.ndarray,
    num: int,
    rng: np.random.Generator,
    *,
    sigma_px: float = 40.0,
    size: int = SAMPLE_SIZE,
) -> np.ndarray:
    """Neighbour-biased minimal samples (Toldo & Fusiello; thesis 7.3.6.2).

    Args:
        x: (N, 2) feature positions, pixels (N >= size).
        num: how many samples.
        rng: the random generator.
        sigma_px: scale of ``P(j | i) ~ exp(-|x_j - x_i|^2 / sigma^2)``, pixels.
        size: features per sample.

    Returns:
        (num, size) int64 feature indices; the features of a sample are distinct.

    Raises:
        ValueError: if there are fewer than ``size`` features or an argument is
            out of range.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"x: expected shape (N, 2), got {x.shape}")
    n = x.shape[0]
    if n < size:
        raise ValueError(f"x: need at least {size} features for a minimal sample, got {n}")
    if int(num) < 0:
        raise ValueError(f"num: expected >= 0, got {num}")
    if not np.isfinite(sigma_px) or sigma_px <= 0:
        raise ValueError(f"sigma_px: expected a positive number of pixels, got {sigma_px}")
    num = int(num)
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2)
    w = np.exp(-d2 / float(sigma_px) ** 2)
    np.fill_diagonal(w, 0.0)
    # Far from everything (w underflows to 0 in a row): fall back to uniform.
    empty = w.sum(axis=1) <= 0
    w[empty] = 1.0
    np.fill_diagonal(w, 0.0)
    cdf = np.cumsum(w, axis=1)
    cdf /= cdf[:, -1:]
    # Monotone flattening: row i's cdf lives in (i, i + 1].
    flat = (cdf + np.arange(n)[:, None]).ravel()
    out = np.empty((num, size), dtype=np.int64)
    out[:, 0] = rng.integers(0, n, size=num)  # the first feature is uniform
    pending = np.arange(num)
    extra = 2 * size  # candidates drawn per sample (with replacement)
    while pending.size and extra <= 8 * size:
        first = out[pending, 0]
        u = rng.random((pending.size, extra))
        cand = np.searchsorted(flat, first[:, None] + u, side="left") - first[:, None] * n
        cand = np.clip(cand, 0, n - 1)
        # Keep the first size-1 distinct candidates of each row, in draw order.
        order = np.argsort(cand, axis=1, kind="stable")
        s = np.take_along_axis(cand, order, axis=1)
        dup = np.zeros_like(s, dtype=bool)
        dup[:, 1:] = s[:, 1:] == s[:, :-1]
        dup |= s == first[:, None]
        keep = np.empty_like(dup)
        np.put_along_axis(keep, order, ~dup, axis=1)
        enough = keep.sum(axis=1) >= size - 1
        rows = np.flatnonzero(enough)
        if rows.size:
            kept = keep[rows]
            pick = kept & (np.cumsum(kept, axis=1) <= size - 1)
            out[pending[rows], 1:] = cand[rows][pick].reshape(rows.size, size - 1)
        pending = pending[~enough]
        extra *= 2  # the rest have small neighbourhoods: draw more candidates
    for r in pending:  # rare: sample exactly, without replacement
        i = out[r, 0]
        p = w[i] + 1e-12 * (np.arange(n) != i)  # every other feature stays possible
        out[r, 1:] = rng.choice(n, size=size - 1, replace=False, p=p / p.sum())
    return out


def preference_matrix(
    x1: np.ndarray,
    x2: np.ndarray,
    samples: np.ndarray,
    *,
    threshold_px: float = 2.5,
    chunk: int = 4096,
) -> tuple[np.ndarray, np.ndarray]:
    """Hypotheses from minimal samples and the features that prefer each.

    Args:
        x1, x2: (N, 2) feature positions in frames tau1 and tau2, pixels.
        samples: (M, 8) feature indices.
        threshold_px: Sampson distance threshold, pixels.
        chunk: hypotheses per block.

    Returns:
        ``(preference, F)``: (N, M) bool, True where feature i is in the
        consensus set of hypothesis m; and (M, 3, 3) the hypotheses.
    """
    x1, x2 = _check_views(x1, x2)
    samples = np.asarray(samples, dtype=np.int64)
    if samples.ndim != 2 or samples.shape[1] < SAMPLE_SIZE:
        raise ValueError(f"samples: expected shape (M, >= 8), got {samples.shape}")
    if samples.size and (samples.min() < 0 or samples.max() >= x1.shape[0]):
        raise ValueError(f"samples: indices must be in [0, {x1.shape[0]})")
    pref = np.empty((x1.shape[0], samples.shape[0]), dtype=bool)
    Fs = np.empty((samples.shape[0], 3, 3))
    for start in range(0, samples.shape[0], int(chunk)):
        block = samples[start : start + int(chunk)]
        F = eight_point(x1[block], x2[block])
        Fs[start : start + block.shape[0]] = F
        pref[:, start : start + block.shape[0]] = sampson_inliers(
            F, x1, x2, threshold_px, chunk=int(chunk)
        ).T
    return pref, Fs


def jlinkage_cluster(preference: np.ndarray, *, gemm_chunk: int = 65536) -> np.ndarray:
    """Agglomerative clustering of preference sets by Jaccard distance.

    Args:
        preference: (N, M) bool preference matrix.
        gemm_chunk: hypotheses per block of the initial intersection GEMM.

    Returns:
        (N,) int64 labels 0..C-1, largest cluster first (ties by smallest
        member). Features with empty preference sets stay singletons.
    """
    P = np.asarray(preference, dtype=bool)
    if P.ndim != 2:
        raise ValueError(f"preference: expected an (N, M) bool matrix, got shape {P.shape}")
    n, m = P.shape
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    inter = np.zeros((n, n), dtype=np.float64)
    for start in range(0, m, int(gemm_chunk)):
        block = P[:, start : start + int(gemm_chunk)].astype(np.float32)
        inter += block @ block.T
    size = np.diag(inter).copy()
    union = size[:, None] + size[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        D = np.where(union > 0, 1.0 - inter / np.where(union > 0, union, 1.0), 1.0)
    np.fill_diagonal(D, np.inf)
    packed = np.packbits(P, axis=1)
    sets = packed.copy()
    counts = size.astype(np.int64)
    members = np.arange(n)  # cluster representative of each feature
    active = np.ones(n, dtype=bool)
    while True:
        flat = int(np.argmin(D))
        i, j = divmod(flat, n)
        if not D[i, j] < 1.0:
            break
        # Merge j into i: the cluster's preference set is the intersection.
        sets[i] &= sets[j]
        counts[i] = int(np.bitwise_count(sets[i]).sum())
        active[j] = False
        members[members == j] = i
        D[j, :] = np.inf
        D[:, j] = np.inf
        rows = np.flatnonzero(active)
        rows = rows[rows != i]
        if rows.size:
            inter_i = np.bitwise_count(sets[rows] & sets[i]).sum(axis=1).astype(np.float64)
            union_i = counts[rows] + counts[i] - inter_i
            with np.errstate(invalid="ignore", divide="ignore"):
                d = np.where(union_i > 0, 1.0 - inter_i / np.where(union_i > 0, union_i, 1.0), 1.0)
            D[i, rows] = d
            D[rows, i] = d
    reps, labels = np.unique(members, return_inverse=True)
    sizes = np.bincount(labels)
    first = np.array([np.flatnonzero(labels == c)[0] for c in range(reps.size)])
    order = np.lexsort((first, -sizes))
    rename = np.empty_like(order)
    rename[order] = np.arange(order.size)
    return rename[labels].astype(np.int64)


def jlinkage(
    x1: np.ndarray,
    x2: np.ndarray,
    *,
    config: JLinkageConfig | None = None,
    rng: np.random.Generator | None = None,
) -> JLinkageResult:
    """Groups features by the rigid motion (fundamental matrix) that explains them.

    Args:
        x1: (N, 2) feature positions in frame tau1, pixels.
        x2: (N, 2) positions of the same features in frame tau2.
        config: J-Linkage parameters (``JLinkageConfig()`` if None).
        rng: random generator for the sampling (``default_rng(0)`` if None).

    Returns:
        The clusters, preference matrix and samples.

    Raises:
        ValueError: for mismatched or non-finite positions or fewer than 8 features.
    """
    config = JLinkageConfig() if config is None else config
    rng = np.random.default_rng(0) if rng is None else rng
    x1, x2 = _check_views(x1, x2)
    samples = sample_minimal_sets(
        x1, int(config.num_hypotheses), rng, sigma_px=float(config.sigma_px)
    )
    pref, _ = preference_matrix(
        x1, x2, samples, threshold_px=float(config.threshold_px), chunk=int(config.chunk)
    )
    labels = jlinkage_cluster(pref)
    return JLinkageResult(
        labels=labels,
        num_clusters=int(labels.max()) + 1 if labels.size else 0,
        preference=pref,
        samples=samples,
    )
