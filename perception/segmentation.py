"""3-D rigid-body segmentation of feature tracks (thesis chapter 7).

The features are the vertices of a weighted graph; the weight of an edge is
the product of the beliefs of all predictors that the two features lie on the
same rigid body (``w_ij = prod_k P_k(f_i, f_j)``, thesis 7.3). Zero-weight edges
are dropped and the graph is split by recursive min-cut into highly connected
subgraphs (:mod:`perception.clustering`), stopping when a split would remove
more than half of the edge weight; clusters with fewer than 8 features are
discarded (label -1).

Beyond the thesis (engineer K): after the recursion, a whole cluster whose
internal density is at most ``stop_fraction`` of the densest cluster's is
discarded too (``SegmentationConfig.drop_sparse_clusters``): bad features
(jumping, drifting, swapped) are weakly tied to everything, and eight or more
of them otherwise came out as an extra body. The vertex polish runs to
convergence (up to 10 passes, was 3). ``benchmarks/segmentation.py`` prints
the thesis-literal row (``drop_sparse_clusters=False, polish_passes=3``) next
to the default.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from perception.clustering import ClusteringConfig, cluster_affinity
from perception.evidence import FeatureTracks, Segmentation
from perception.predictors import (
    color_segmentation,
    fundamental_matrix,
    long_distance,
    relative_motion,
    short_distance,
    triangulation,
)

__all__ = [
    "DEFAULT_BASELINE",
    "DEFAULT_PREDICTORS",
    "adjusted_rand_index",
    "Predictor",
    "SegmentationConfig",
    "edge_weights",
    "segment_rigid_bodies",
]

#: A predictor: ``predictor(tracks, *, rng) -> (N, N)`` beliefs in [0, 1].
Predictor = Callable[..., np.ndarray]

#: The six predictors of thesis section 7.3, in the thesis's order.
DEFAULT_PREDICTORS: tuple[Predictor, ...] = (
    relative_motion,
    short_distance,
    long_distance,
    color_segmentation,
    triangulation,
    fundamental_matrix,
)


#: The spatial priors among the default predictors (see ``segment_rigid_bodies``).
DEFAULT_BASELINE: tuple[Predictor, ...] = (short_distance, long_distance)


@dataclass(frozen=True, kw_only=True)
class SegmentationConfig:
    """Parameters of the segmentation (the predictors carry their own).

    Fields:
        min_cluster_size: clusters with fewer features are discarded (thesis: 8).
        stop_fraction: the min-cut recursion's stopping rule (thesis: 1/2; see
            :class:`perception.clustering.ClusteringConfig`).
        min_valid_frames: a feature needs at least this many valid frames to
            take part (a single observation shows no motion).
        motion_threshold_px: if no pair of features changes its image distance
            by more than this (eps_RM, pixels), nothing moved relative to
            anything: one body, ``no_relative_motion=True``.
        polish_passes: at most this many passes moving each kept feature to the
            cluster it is most strongly tied to (see
            :class:`perception.clustering.ClusteringConfig`).
        drop_sparse_clusters: discard clusters whose internal density is at
            most ``stop_fraction`` of the densest cluster's (groups of bad
            features; see the module docstring). False: E's first version.
    """

    min_cluster_size: int = 8
    stop_fraction: float = 0.5
    min_valid_frames: int = 2
    motion_threshold_px: float = 5.0
    polish_passes: int = 10
    drop_sparse_clusters: bool = True

    def __post_init__(self):
        if int(self.min_cluster_size) < 1:
            raise ValueError(f"min_cluster_size: expected >= 1, got {self.min_cluster_size}")
        if not 0.0 < float(self.stop_fraction) < 1.0:
            raise ValueError(f"stop_fraction: expected a value in (0, 1), got {self.stop_fraction}")
        if int(self.min_valid_frames) < 2:
            raise ValueError(f"min_valid_frames: expected >= 2, got {self.min_valid_frames}")
        value = float(self.motion_threshold_px)
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"motion_threshold_px: expected a finite value >= 0, got {value}")
        if int(self.polish_passes) < 0:
            raise ValueError(f"polish_passes: expected >= 0, got {self.polish_passes}")


def _predictor_name(p: Predictor) -> str:
    return getattr(p, "__name__", None) or getattr(getattr(p, "func", None), "__name__", repr(p))


def _evaluate(
    tracks: FeatureTracks,
    predictors: Sequence[Predictor],
    rng: np.random.Generator,
    computed: dict[Predictor, np.ndarray] | None = None,
) -> list[np.ndarray]:
    n = tracks.num_features
    out = []
    for p in predictors:
        P = computed[p] if computed is not None and p in computed else p(tracks, rng=rng)
        P = np.asarray(P, dtype=np.float64)
        name = _predictor_name(p)
        if P.shape != (n, n):
            raise ValueError(f"predictors: {name} returned shape {P.shape}, expected {(n, n)}")
        if not np.all(np.isfinite(P)) or P.min() < 0.0 or P.max() > 1.0:
            raise ValueError(f"predictors: {name} returned values outside [0, 1] or not finite")
        out.append(P)
    return out


def _product(matrices: Sequence[np.ndarray], n: int) -> np.ndarray:
    W = np.ones((n, n))
    for P in matrices:
        W *= P
    W = 0.5 * (W + W.T)
    np.fill_diagonal(W, 0.0)
    return W


def edge_weights(
    tracks: FeatureTracks,
    predictors: Sequence[Predictor] = DEFAULT_PREDICTORS,
    *,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """The product of the predictors' beliefs, ``w_ij = prod_k P_k(f_i, f_j)``.

    Args:
        tracks: the feature tracks (N features).
        predictors: callables ``p(tracks, *, rng) -> (N, N)`` in [0, 1].
        rng: passed to every predictor (``default_rng(0)`` if None).

    Returns:
        (N, N) symmetric weights in [0, 1], diagonal 0.

    Raises:
        ValueError: if a predictor returns the wrong shape, non-finite values
            or values outside [0, 1].
    """
    rng = np.random.default_rng(0) if rng is None else rng
    return _product(_evaluate(tracks, tuple(predictors), rng), tracks.num_features)


def segment_rigid_bodies(
    tracks: FeatureTracks,
    *,
    predictors: Sequence[Predictor] = DEFAULT_PREDICTORS,
    baseline: Sequence[Predictor] = DEFAULT_BASELINE,
    config: SegmentationConfig | None = None,
    rng: np.random.Generator | None = None,
    image: np.ndarray | None = None,
) -> Segmentation:
    """Groups tracked features into rigid bodies (thesis 7.3-7.4).

    Args:
        tracks: the feature tracks of one interaction.
        predictors: the pairwise predictors whose beliefs are multiplied
            (default: the thesis's six). Add one by passing a longer sequence.
        baseline: those of ``predictors`` that are spatial priors rather than
            evidence (default: short and long distance). Their product is the
            clustering's *capacity*: the weight a pair would have if it were on
            one body. The stopping rule compares mean weight per unit of
            capacity across a cut and inside the pieces, so a body wider than
            the long-distance cut-off (160 px), whose far-apart features are
            unconnected by design, is not split for that alone (see
            :func:`perception.clustering.cluster_affinity`). An empty sequence
            compares plain per-pair means.
        config: segmentation parameters (``SegmentationConfig()`` if None).
        rng: random generator for the randomized predictors
            (``numpy.random.default_rng(0)`` if None).
        image: optional (height, width, 3) uint8 first frame for the color
            predictor; replaces ``tracks.first_image``.

    Returns:
        A ``Segmentation`` over all features of ``tracks``: labels 0.. for the
        bodies found (largest first), -1 for discarded features. When nothing
        moved relative to anything, every usable feature is body 0 and
        ``no_relative_motion`` is True.

    Raises:
        ValueError: if ``tracks`` is not a ``FeatureTracks``, has fewer than 2
            frames or fewer than ``config.min_cluster_size`` features valid in
            at least ``config.min_valid_frames`` frames, if ``image`` does not
            have the tracks' image size, or if a predictor misbehaves.
            (Non-finite valid positions and mismatched array shapes are refused
            when the ``FeatureTracks`` is built.)
    """
    config = SegmentationConfig() if config is None else config
    rng = np.random.default_rng(0) if rng is None else rng
    if not isinstance(tracks, FeatureTracks):
        raise ValueError(f"tracks: expected a FeatureTracks, got {type(tracks).__name__}")
    if tracks.num_frames < 2:
        raise ValueError(f"tracks: expected at least 2 frames, got {tracks.num_frames}")
    if image is not None:
        width, height = tracks.image_size
        image = np.asarray(image)
        if image.shape != (height, width, 3):
            raise ValueError(
                f"image: expected shape ({height}, {width}, 3) for image_size "
                f"{tracks.image_size}, got {image.shape}"
            )
        tracks = dataclasses.replace(tracks, first_image=image)
    predictors = tuple(predictors)
    baseline = tuple(baseline)
    for p in predictors + baseline:
        if not callable(p):
            raise ValueError(f"predictors: expected callables, got {type(p).__name__}")
    usable = np.flatnonzero(tracks.valid.sum(axis=1) >= int(config.min_valid_frames))
    min_size = int(config.min_cluster_size)
    if usable.size < min_size:
        raise ValueError(
            f"tracks: expected at least {min_size} features valid in at least "
            f"{config.min_valid_frames} frames, got {usable.size}"
        )
    sub = tracks.subset(usable)
    labels = np.full(tracks.num_features, -1, dtype=np.int64)

    # No relative motion at all: one body (a finding, not a failure).
    rm = relative_motion(sub, threshold_px=float(config.motion_threshold_px))
    if np.all(rm == 1.0):
        labels[usable] = 0
        return Segmentation(
            feature_ids=tracks.ids,
            labels=labels,
            num_bodies=1,
            no_relative_motion=True,
            message=f"no relative motion among {usable.size} features: one body",
        )
    computed = {}
    if relative_motion in predictors and float(config.motion_threshold_px) == 5.0:
        computed[relative_motion] = rm  # same threshold as the predictor's default
    matrices = _evaluate(sub, predictors, rng, computed)
    W = _product(matrices, sub.num_features)
    C = _product(
        [P for p, P in zip(predictors, matrices, strict=True) if p in baseline], sub.num_features
    )
    sub_labels = cluster_affinity(
        W,
        capacity=C,
        config=ClusteringConfig(
            min_size=min_size,
            stop_fraction=float(config.stop_fraction),
            polish_passes=int(config.polish_passes),
            drop_sparse_clusters=bool(config.drop_sparse_clusters),
        ),
    )
    labels[usable] = sub_labels
    num_bodies = int(sub_labels.max()) + 1 if sub_labels.size else 0
    kept = int(np.count_nonzero(labels >= 0))
    return Segmentation(
        feature_ids=tracks.ids,
        labels=labels,
        num_bodies=num_bodies,
        ok=num_bodies > 0,
        message=(
            f"{num_bodies} bodies from {kept} of {tracks.num_features} features"
            if num_bodies > 0
            else f"no cluster of at least {min_size} features among {usable.size}"
        ),
    )


def adjusted_rand_index(labels_true: np.ndarray, labels_pred: np.ndarray) -> float:
    """Adjusted Rand index of two labelings (Hubert & Arabie), for evaluation.

    Args:
        labels_true: (N,) int reference labels.
        labels_pred: (N,) int predicted labels; every -1 counts as its own
            singleton cluster (a discarded feature is grouped with nothing).

    Returns:
        ARI in [-1, 1]: 1 for identical partitions, about 0 for chance.

    Raises:
        ValueError: if the shapes differ.
    """
    a = np.asarray(labels_true, dtype=np.int64).ravel()
    b = np.asarray(labels_pred, dtype=np.int64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"labels_pred: expected shape {a.shape}, got {b.shape}")
    n = a.size
    if n < 2:
        return 1.0
    b = b.copy()
    noise = b < 0
    b[noise] = b.max(initial=-1) + 1 + np.arange(int(noise.sum()))
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    table = np.zeros((ai.max() + 1, bi.max() + 1), dtype=np.int64)
    np.add.at(table, (ai, bi), 1)

    def pairs(x):
        x = np.asarray(x, dtype=np.float64)
        return float((x * (x - 1) / 2.0).sum())

    index = pairs(table)
    sum_a = pairs(table.sum(axis=1))
    sum_b = pairs(table.sum(axis=0))
    expected = sum_a * sum_b / (n * (n - 1) / 2.0)
    maximum = 0.5 * (sum_a + sum_b)
    if maximum == expected:
        return 1.0 if index == expected else 0.0
    return float((index - expected) / (maximum - expected))
