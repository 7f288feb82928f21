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

With depth (engineer A, session 2): :data:`RGBD_PREDICTORS` adds the metric
:func:`perception.predictors.rigid_motion_3d` predictor to the six, and after
the clustering :func:`merge_rigid_clusters` merges clusters whose union still
fits one rigid motion of the depth points (graded beliefs can cut a large
body in two), splits a cluster that no one motion carries into the rigid pieces
it holds (two links the min-cut left together; session 16) and drops what fits
none (tracks that slid). On rendered
scenes the image-only predictors confirm too few same-body pairs for the
product to separate bodies (``benchmarks/sim_segmentation.py``); the 3-D
motion model does not suffer from perspective.

Depth outliers and track lag (session 3, measured on the recorded thesis scenes):
a feature that a moving body covers keeps its image position but takes the
occluder's depth, so its 3-D track jumps along the viewing ray
(:func:`perception.rgbd.drop_depth_jumps`, ``SegmentationConfig.depth_jump_m``:
371 features of the ten scenes, 367 of them truly off their body after the
jump; a cupboard's and an elevator's frame features came out as extra bodies).
Its depth is forgotten from the jump on, before any predictor reads it. And the
rigid merge's tolerance grows with the distance a point moves
(``rigid_merge_relative``): LK tracks lag, and features on a door's edge slid
15 mm of its 190 mm turn, which split a refrigerator door in two.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from perception.clustering import ClusteringConfig, cluster_affinity
from perception.evidence import FeatureTracks, Segmentation
from perception.predictors import (
    _weighted_kabsch,
    color_segmentation,
    distance_3d,
    fundamental_matrix,
    long_distance,
    relative_motion,
    rigid_motion_3d,
    short_distance,
    triangulation,
)
from perception.rgbd import drop_depth_jumps

__all__ = [
    "DEFAULT_BASELINE",
    "DEFAULT_PREDICTORS",
    "DEPTH_PREDICTORS",
    "RGBD_PREDICTORS",
    "adjusted_rand_index",
    "drop_arm_dragged",
    "Predictor",
    "SegmentationConfig",
    "edge_weights",
    "merge_rigid_clusters",
    "prior_labels_from_points",
    "segment_rigid_bodies",
    "split_rigid_pieces",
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


#: With depth (an RGB-D camera): the six and the metric 3-D rigid-motion predictor.
RGBD_PREDICTORS: tuple[Predictor, ...] = (*DEFAULT_PREDICTORS, rigid_motion_3d)


#: The predictors here that read the depth points (``tracks.xyz``).
DEPTH_PREDICTORS: tuple[Predictor, ...] = (rigid_motion_3d, distance_3d)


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
        rigid_merge: merge two clusters whose union still moves as one rigid
            body and drop clusters that move no rigid way, measured on the
            depth points (see :func:`merge_rigid_clusters`). None (default):
            when the tracks carry ``xyz`` and a depth predictor of this
            project (:data:`DEPTH_PREDICTORS`) is among the predictors, so
            that an image-only predictor set stays image-only; True: whenever
            the tracks carry ``xyz``; False: never.
        rigid_merge_threshold_m: the merge's inlier distance, metres.
        rigid_merge_share: the merge's share test (see
            :func:`merge_rigid_clusters`), in (0, 1].
        rigid_merge_reassign_passes: the merge's last step, passes moving each
            kept feature to the cluster whose rigid motion carries it best (see
            :func:`merge_rigid_clusters`); 0 disables.
        rigid_merge_relative: the merge's inlier distance grows by this share
            of the distance the motion carries a point (see
            :func:`merge_rigid_clusters`); 0: a fixed distance.
        rigid_merge_split_hypotheses: a cluster that moves no rigid way is split
            into the rigid pieces of at least ``min_cluster_size`` features it
            holds, this many 3-point motions tried per piece (see
            :func:`merge_rigid_clusters`); 0: it is discarded whole. It relies on
            ``depth_jump_m``: without that rule, features a moving body covers take its
            depth and make rigid pieces of their own (benchmarks/results/
            sim_segmentation.md, session 16: cupboard 8 bodies for 2), so with
            ``depth_jump_m=0`` set this to 0 as well.
        depth_jump_m: with depth, each feature's 3-D track ends where its depth
            jumps by more than this along the viewing ray in one frame (it was
            covered by a moving body; :func:`perception.rgbd.drop_depth_jumps`),
            before any predictor reads it; 0 disables.
        sparse_drop_with_merge: when the rigid merge runs, the sparse-cluster
            drop (``drop_sparse_clusters``) runs too (before the merge) only if
            True. By default the merge's rigid tests replace it: a cluster is
            kept when one rigid motion carries its points (bad features, which
            the drop is for, fit none and the merge drops them), not judged by
            its graph density next to the static background's, which a moving
            body with lagging tracks never matches: the drop removed a pushed
            shelf's 75-feature piece before the merge could join it (0.60 of its
            features kept), and every piece of a slid pair of scissors.
        arm_margin_px: with the tracks' ``arm_distance_px`` (the tracker's distance of
            each feature to the arm's pixels), a body other than the largest, of at most
            ``arm_max_features`` features, whose features all but ``1 - arm_share`` came
            within this many pixels of the arm is discarded (:func:`drop_arm_dragged`):
            features beside the fingertip that the arm's retract dragged along its edge
            move rigidly together and pass every other test (benchmarks/results/
            tracking.md: such features, 4-14 px from the arm, made a 12-feature body and
            the refrigerator's door two bodies). A pushed link keeps features farther from
            the fingertip (the scissors' blades: 11-21 % of them within 16 px) and has
            more features (the catalog's links show at least 100) -- except where the arm
            hides it: the office door's leaf at benchmarks/tasks.py seed 3 showed 16
            features, all within 16 px of the arm (median 5.4 px), and with at most 40
            it was dropped and the hinge lost. The size is the only measure found so far
            that tells the two apart (12 against 16 features); a test of the kinematics
            (a dragged cluster has no joint to any body) would be the better rule. 0
            disables.
        arm_share: see ``arm_margin_px``, in (0, 1].
        arm_max_features: see ``arm_margin_px`` (>= 1).
        prior_radius_m: with earlier bodies given (``prior_bodies`` of
            :func:`segment_rigid_bodies`), a feature lies on the earlier body with a
            point within this distance of its first 3-D position, the nearest one.
        rigid_merge_prior_tolerance_m: the rigid merge's test for two clusters on two
            different earlier bodies (``prior_tolerance_m`` of
            :func:`merge_rigid_clusters`).
    """

    min_cluster_size: int = 8
    stop_fraction: float = 0.5
    min_valid_frames: int = 2
    motion_threshold_px: float = 5.0
    polish_passes: int = 10
    drop_sparse_clusters: bool = True
    rigid_merge: bool | None = None
    rigid_merge_threshold_m: float = 0.01
    rigid_merge_share: float = 0.9
    rigid_merge_reassign_passes: int = 2
    rigid_merge_relative: float = 0.1
    rigid_merge_split_hypotheses: int = 200
    depth_jump_m: float = 0.01
    sparse_drop_with_merge: bool = False
    arm_margin_px: float = 16.0
    arm_share: float = 0.9
    arm_max_features: int = 14
    prior_radius_m: float = 0.015
    rigid_merge_prior_tolerance_m: float = 0.0015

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
        value = float(self.rigid_merge_threshold_m)
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"rigid_merge_threshold_m: expected a finite value > 0, got {value}")
        for name in ("rigid_merge_relative", "depth_jump_m", "arm_margin_px"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name}: expected a finite value >= 0, got {value}")
        if int(self.rigid_merge_reassign_passes) < 0:
            raise ValueError(
                "rigid_merge_reassign_passes: expected >= 0, got "
                f"{self.rigid_merge_reassign_passes}"
            )
        if int(self.rigid_merge_split_hypotheses) < 0:
            raise ValueError(
                "rigid_merge_split_hypotheses: expected >= 0, got "
                f"{self.rigid_merge_split_hypotheses}"
            )
        for name in ("prior_radius_m", "rigid_merge_prior_tolerance_m"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a distance > 0 in m, got {value}")
        if int(self.arm_max_features) < 1:
            raise ValueError(f"arm_max_features: expected >= 1, got {self.arm_max_features}")
        if not 0.0 < float(self.arm_share) <= 1.0:
            raise ValueError(f"arm_share: expected a value in (0, 1], got {self.arm_share}")
        if not 0.0 < float(self.rigid_merge_share) <= 1.0:
            raise ValueError(
                f"rigid_merge_share: expected a value in (0, 1], got {self.rigid_merge_share}"
            )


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
    prior_bodies: dict | None = None,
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
        prior_bodies: optional earlier model's bodies, body id -> (M, 3) world points
            where its features were last seen (what the robot knows from earlier
            interactions); with the tracks' ``xyz`` and ``X_WC`` the rigid merge holds
            clusters on two different earlier bodies to a tighter test (see
            :func:`merge_rigid_clusters`, ``prior_labels``). None or empty: no prior.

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
    if sub.xyz is not None and float(config.depth_jump_m) > 0:
        sub = drop_depth_jumps(sub, max_step_m=float(config.depth_jump_m))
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
    use_depth = any(p in DEPTH_PREDICTORS for p in predictors)
    merge = use_depth if config.rigid_merge is None else bool(config.rigid_merge)
    merge = merge and sub.xyz is not None
    # With the rigid merge, its rigid tests replace the sparse-cluster drop (see
    # SegmentationConfig.sparse_drop_with_merge).
    sparse_drop = bool(config.drop_sparse_clusters) and (
        not merge or bool(config.sparse_drop_with_merge)
    )
    sub_labels = cluster_affinity(
        W,
        capacity=C,
        config=ClusteringConfig(
            min_size=min_size,
            stop_fraction=float(config.stop_fraction),
            polish_passes=int(config.polish_passes),
            drop_sparse_clusters=sparse_drop,
        ),
    )
    if merge:
        prior = None
        if prior_bodies:
            prior = prior_labels_from_points(sub, prior_bodies, radius=float(config.prior_radius_m))
        sub_labels = merge_rigid_clusters(
            sub,
            sub_labels,
            threshold_m=float(config.rigid_merge_threshold_m),
            share=float(config.rigid_merge_share),
            reassign_passes=int(config.rigid_merge_reassign_passes),
            relative=float(config.rigid_merge_relative),
            split_min_size=max(3, min_size),
            split_hypotheses=int(config.rigid_merge_split_hypotheses),
            prior_labels=prior,
            prior_tolerance_m=float(config.rigid_merge_prior_tolerance_m),
        )
    dragged = 0
    if sub.arm_distance_px is not None and float(config.arm_margin_px) > 0:
        before = int(sub_labels.max()) + 1 if sub_labels.size else 0
        sub_labels = drop_arm_dragged(
            sub_labels,
            sub.arm_distance_px,
            margin_px=float(config.arm_margin_px),
            share=float(config.arm_share),
            max_features=int(config.arm_max_features),
        )
        dragged = before - (int(sub_labels.max()) + 1 if sub_labels.size else 0)
    labels[usable] = sub_labels
    num_bodies = int(sub_labels.max()) + 1 if sub_labels.size else 0
    kept = int(np.count_nonzero(labels >= 0))
    note = f" ({dragged} dropped: only features beside the arm)" if dragged else ""
    return Segmentation(
        feature_ids=tracks.ids,
        labels=labels,
        num_bodies=num_bodies,
        ok=num_bodies > 0,
        message=(
            f"{num_bodies} bodies from {kept} of {tracks.num_features} features{note}"
            if num_bodies > 0
            else f"no cluster of at least {min_size} features among {usable.size}"
        ),
    )


def prior_labels_from_points(
    tracks: FeatureTracks, prior_bodies: dict, *, radius: float = 0.015
) -> np.ndarray | None:
    """The earlier body each feature lies on: the body of the nearest of their points
    (world) within ``radius`` of the feature's first known 3-D position.

    Args:
        tracks: the tracks (camera-frame ``xyz`` and ``X_WC`` needed).
        prior_bodies: body id -> (M, 3) world points (non-finite rows ignored).
        radius: metres (> 0).

    Returns:
        (N,) int body ids, -1 where no point is that close or the feature has no depth;
        None when the tracks have no ``xyz`` or ``X_WC``.

    Raises:
        ValueError: for a radius that is not positive, or points not (M, 3).
    """
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius: expected a distance > 0 in m, got {radius}")
    if tracks.xyz is None or tracks.X_WC is None:
        return None
    ids, points = [], []
    for body, p in prior_bodies.items():
        p = np.asarray(p, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"prior_bodies[{body}]: expected (M, 3) points, got {p.shape}")
        p = p[np.all(np.isfinite(p), axis=1)]
        points.append(p)
        ids.append(np.full(len(p), int(body), dtype=np.int64))
    out = np.full(tracks.num_features, -1, dtype=np.int64)
    if sum(len(p) for p in points) == 0:
        return out
    known = tracks.valid & np.all(np.isfinite(tracks.xyz), axis=2)
    has = known.any(axis=1)
    first = np.argmax(known, axis=1)
    p_C = tracks.xyz[np.arange(tracks.num_features), first]
    X = np.asarray(tracks.X_WC, dtype=np.float64)
    p_W = p_C[has] @ X[:3, :3].T + X[:3, 3]
    d, k = cKDTree(np.concatenate(points)).query(p_W, k=1)
    out[np.flatnonzero(has)] = np.where(d <= radius, np.concatenate(ids)[k], -1)
    return out


def drop_arm_dragged(
    labels: np.ndarray,
    arm_distance_px: np.ndarray,
    *,
    margin_px: float,
    share: float,
    max_features: int | None = None,
) -> np.ndarray:
    """Discards the small bodies made (almost) only of features that came close to the arm.

    Args:
        labels: (N,) int body per feature (-1: discarded).
        arm_distance_px: (N,) each feature's least distance to the arm's pixels.
        margin_px: a feature within this distance was beside the arm (> 0).
        share: a body is discarded when at least this share of its features was beside
            the arm, in (0, 1]. The largest body (the static scene, ordinarily) is kept.
        max_features: only bodies of at most this many features are discarded (None: any).

    Returns:
        The labels with those bodies' features -1, the rest renumbered 0.. largest first.

    Raises:
        ValueError: mismatched lengths or bad parameters.
    """
    labels = np.asarray(labels, dtype=np.int64)
    dist = np.asarray(arm_distance_px, dtype=float)
    if dist.shape != labels.shape:
        raise ValueError(
            f"arm_distance_px: expected shape {labels.shape} like labels, got {dist.shape}"
        )
    if not (np.isfinite(margin_px) and margin_px > 0):
        raise ValueError(f"margin_px: expected a positive distance, got {margin_px}")
    if not 0.0 < share <= 1.0:
        raise ValueError(f"share: expected a value in (0, 1], got {share}")
    if max_features is not None and int(max_features) < 1:
        raise ValueError(f"max_features: expected >= 1 or None, got {max_features}")
    limit = np.inf if max_features is None else int(max_features)
    bodies = [b for b in np.unique(labels) if b >= 0]
    if len(bodies) < 2:
        return labels.copy()
    largest = max(bodies, key=lambda b: (np.count_nonzero(labels == b), -b))
    out = labels.copy()
    for b in bodies:
        rows = labels == b
        small = np.count_nonzero(rows) <= limit
        if b != largest and small and np.mean(dist[rows] < margin_px) >= share:
            out[rows] = -1
    return out if np.array_equal(out, labels) else _renumber(out)


def _renumber(labels: np.ndarray) -> np.ndarray:
    """Labels 0.. largest cluster first (ties by smallest index); -1 stays -1."""
    kept = [np.flatnonzero(labels == c) for c in np.unique(labels) if c >= 0]
    kept.sort(key=lambda c: (-c.size, int(c.min())))
    out = np.full(labels.size, -1, dtype=np.int64)
    for i, c in enumerate(kept):
        out[c] = i
    return out


def _tolerance2(pred: np.ndarray, x0: np.ndarray, threshold_m: float, relative: float):
    """Squared inlier distance of points carried to ``pred`` from ``x0``.

    ``threshold_m + relative * |pred - x0|``: tracking error grows with the image
    motion (an LK track lags a few per cent of it, a feature on an occluding edge
    slides along it), so a point that the motion carries far is allowed a
    proportionally larger residual.
    """
    if relative <= 0:
        return threshold_m**2
    return (threshold_m + relative * np.linalg.norm(pred - x0, axis=-1)) ** 2


def _rigid_motions(
    x0: np.ndarray,
    xk: np.ndarray,
    kn: np.ndarray,
    rows: np.ndarray,
    threshold_m: float,
    relative: float = 0.0,
):
    """The rigid motion of ``rows`` per compared frame, refitted once on its inliers.

    ``x0`` (n, 3) reference points, ``xk`` (K, n, 3) points in the compared frames, ``kn``
    (K, n) where they are known. Per compared frame, the least-squares (Kabsch) transform
    of the rows is fitted and refitted once on its inliers (the points it carries within
    the tolerance, :func:`_tolerance2`, in every frame), so that another body's points do
    not drag it.

    Returns:
        (R (1, K, 3, 3), t (1, K, 3), frame_ok (1, K), ok (len(rows),)): the motions, the
        frames where the rows define one, and the rows the motion carries within the
        tolerance in every frame where they are known (a row known in no such frame is
        an inlier: nothing speaks against it).
    """
    w = kn[:, rows][None]  # (1, K, r)
    xr0, xrk = x0[rows], xk[:, rows]
    R, t, frame_ok = _weighted_kabsch(xr0, xrk, w, 3)
    used = frame_ok[0][:, None] & kn[:, rows]  # frames where the rows define a motion
    for step in range(2):
        pred = np.einsum("hkij,nj->hkni", R, xr0) + t[:, :, None, :]
        res2 = ((pred - xrk[None]) ** 2).sum(axis=-1)[0]  # (K, r)
        tol2 = _tolerance2(pred[0], xr0[None], threshold_m, relative)
        ok = ~np.any(used & (res2 > tol2), axis=0)
        if step == 0:  # refit on the inliers where they still define a motion
            R1, t1, ok1 = _weighted_kabsch(xr0, xrk, w & ok[None, None], 3)
            R = np.where(ok1[..., None, None], R1, R)
            t = np.where(ok1[..., None], t1, t)
    return R, t, frame_ok, ok


def _rms_under(motion, x0: np.ndarray, xk: np.ndarray, kn: np.ndarray, rows: np.ndarray):
    """RMS distance (m) between ``rows``' points and where ``motion`` (from
    :func:`_rigid_motions`) carries them, over the frames where both are known (nan if
    none)."""
    R, t, frame_ok = motion[:3]
    pred = np.einsum("hkij,nj->hkni", R, x0[rows]) + t[:, :, None, :]
    res2 = ((pred[0] - xk[:, rows]) ** 2).sum(axis=-1)  # (K, r)
    known = kn[:, rows] & frame_ok[0][:, None]
    return float(np.sqrt(res2[known].mean())) if known.any() else float("nan")


def split_rigid_pieces(
    x0: np.ndarray,
    xk: np.ndarray,
    kn: np.ndarray,
    rows: np.ndarray,
    *,
    threshold_m: float,
    relative: float = 0.0,
    min_size: int = 8,
    hypotheses: int = 200,
    rng: np.random.Generator | None = None,
) -> list[np.ndarray]:
    """The rigid pieces of a set of points that no one rigid motion carries.

    Sequential RANSAC over the compared frames: ``hypotheses`` rigid motions, each the
    per-frame Kabsch fit of three of the points (one drawn at random, two among its
    eight nearest in the reference frame: a body's points lie together), are scored by
    the points they carry within the tolerance (:func:`_tolerance2`) in every frame where
    the point is known; the best one's inliers, refitted once
    (:func:`_rigid_motions`), are a piece when there are at least ``min_size`` of
    them, and the search goes on in the points left.

    Args:
        x0: (n, 3) reference points.
        xk: (K, n, 3) the points in the compared frames.
        kn: (K, n) where they are known (and known in the reference frame).
        rows: the indices of the points to split.
        threshold_m, relative: the inlier tolerance.
        min_size: the smallest piece (>= 3).
        hypotheses: motions tried per piece (>= 1).
        rng: the samples' generator (``numpy.random.default_rng(0)`` if None).

    Returns:
        The pieces (arrays of indices into ``x0``), largest first; the points in none
        are left out.

    Raises:
        ValueError: ``min_size`` below 3 or ``hypotheses`` below 1.
    """
    if int(min_size) < 3:
        raise ValueError(f"min_size: expected an integer >= 3, got {min_size}")
    if int(hypotheses) < 1:
        raise ValueError(f"hypotheses: expected an integer >= 1, got {hypotheses}")
    rng = np.random.default_rng(0) if rng is None else rng
    left = np.asarray(rows, dtype=np.int64)
    left = left[kn[:, left].any(axis=0)]  # points with motion evidence only
    pieces = []
    while left.size >= int(min_size):
        pts = x0[left]
        k = min(9, left.size)
        near = np.argsort(((pts[:, None] - pts[None]) ** 2).sum(axis=-1), axis=1)[:, 1:k]
        first = rng.integers(0, left.size, int(hypotheses))
        pick = np.argsort(rng.random((int(hypotheses), k - 1)), axis=1)[:, :2]
        sample = np.concatenate([first[:, None], near[first[:, None], pick]], axis=1)
        w = np.zeros((int(hypotheses), kn.shape[0], left.size), dtype=bool)
        w[np.arange(int(hypotheses))[:, None], :, sample] = True
        w &= kn[:, left][None]
        R, t, frame_ok = _weighted_kabsch(pts, xk[:, left], w, 3)
        pred = np.einsum("hkij,nj->hkni", R, pts) + t[:, :, None, :]
        res2 = ((pred - xk[:, left][None]) ** 2).sum(axis=-1)  # (H, K, r)
        tol2 = _tolerance2(pred, pts[None, None], threshold_m, relative)
        used = frame_ok[:, :, None] & kn[:, left][None]
        fits = ~np.any(used & (res2 > tol2), axis=1) & used.any(axis=1)  # (H, r)
        best = int(np.argmax(fits.sum(axis=1)))
        inliers = left[fits[best]]
        if inliers.size < 3:
            break
        inliers = inliers[_rigid_motions(x0, xk, kn, inliers, threshold_m, relative)[3]]
        if inliers.size < int(min_size):
            break
        pieces.append(inliers)
        left = np.setdiff1d(left, inliers)
    pieces.sort(key=lambda piece: (-piece.size, int(piece.min())))
    return pieces


def _reassign_to_best_fit(x0, xk, kn, labels, at_ref, threshold_m):
    """Moves kept features to the cluster whose rigid motion fits them best.

    Returns the new labels and whether any changed.
    """
    ids = [int(c) for c in np.unique(labels) if c >= 0]
    rows = np.flatnonzero((labels >= 0) & at_ref)
    if len(ids) < 2 or rows.size == 0:
        return labels, False
    cost = np.full((len(ids), rows.size), np.inf)
    for k, c in enumerate(ids):
        members = np.flatnonzero((labels == c) & at_ref)
        if members.size < 3:
            continue
        fit = _rigid_motions(x0, xk, kn, members, threshold_m)[3]
        w = kn[:, members[fit]][None]  # fit the motion on the cluster's inliers
        R, t, frame_ok = _weighted_kabsch(x0[members[fit]], xk[:, members[fit]], w, 3)
        pred = np.einsum("hkij,nj->hkni", R, x0[rows]) + t[:, :, None, :]
        res2 = ((pred - xk[:, rows][None]) ** 2).sum(axis=-1)[0]  # (K, r)
        used = frame_ok[0][:, None] & kn[:, rows]
        count = used.sum(axis=0)
        worst = np.where(used, res2, 0.0).max(axis=0)
        mean = np.where(used, res2, 0.0).sum(axis=0) / np.maximum(count, 1)
        cost[k] = np.where((count > 0) & (worst <= threshold_m**2), mean, np.inf)
    best = np.argmin(cost, axis=0)
    fits = np.isfinite(cost[best, np.arange(rows.size)])
    new = labels.copy()
    new[rows[fits]] = np.asarray(ids)[best[fits]]
    return new, bool(np.any(new != labels))


def merge_rigid_clusters(
    tracks: FeatureTracks,
    labels: np.ndarray,
    *,
    threshold_m: float = 0.01,
    share: float = 0.9,
    num_frames: int = 10,
    min_rigid_share: float = 0.5,
    reassign_passes: int = 2,
    relative: float = 0.1,
    split_min_size: int = 8,
    split_hypotheses: int = 200,
    rng: np.random.Generator | None = None,
    prior_labels: np.ndarray | None = None,
    prior_tolerance_m: float = 0.0015,
) -> np.ndarray:
    """Merges clusters whose union still moves as one rigid body (rgbd tracks).

    Pairwise beliefs that fade with distance (a motion hypothesis of a few
    neighbouring points extrapolates poorly to the far side of a large body,
    and the long-distance prior does not connect far features) can make the
    min-cut recursion cut one body in two. With depth the test is direct:
    fit one rigid motion to the union of two clusters (per compared frame,
    least squares from the reference frame, the first frame with depth, to up
    to ``num_frames`` frames spread over the interaction, refitted once on its
    inliers) and count each cluster's points that it carries within
    ``threshold_m + relative * d`` in every frame, ``d`` the distance the
    motion carries the point (LK tracks lag a few per cent of their motion,
    and a door's edge features slid 15 mm of its 190 mm: a refrigerator door
    came out in two pieces). Points known in no compared frame carry no
    evidence and are left out of the shares. The pair merges when, for *both* clusters,
    that share is at least ``share`` times the share that the cluster's own
    rigid fit reaches: two pieces of one body fit one motion; two bodies that
    moved relative to each other by more than the threshold do not (the fit
    follows one of them and the other's points fall out). Greedily, the best
    passing pair merges first, until none passes.

    Args:
        tracks: the tracks the labels belong to; without ``xyz`` the labels
            come back unchanged.
        labels: (N,) int cluster labels, -1 for discarded features.
        threshold_m: inlier distance, metres.
        share: the share test, in (0, 1].
        num_frames: frames compared with the reference frame.
        min_rigid_share: first, a cluster whose own rigid fit carries less
            than this share of its points is split into the rigid pieces it
            holds (:func:`split_rigid_pieces`: two links that the min-cut left
            together, e.g. the planar chain's two moving links at
            benchmarks/tasks.py seed 8, 40 features, whose loss left the model
            without its first joint); what no piece of at least
            ``split_min_size`` features carries is discarded (labels -1): no
            rigid body moves that way (e.g. tracks that slid off their bodies).
            0 disables.
        reassign_passes: last, passes that move each kept feature (with depth
            in the reference frame) to the cluster whose rigid motion carries
            it best (smallest mean squared residual over the compared frames),
            when that motion carries it within ``threshold_m`` in every frame.
            A feature near a joint axis fits both bodies' motions within the
            threshold (the pairwise beliefs cannot tell), but usually one
            clearly better. 0 disables.
        relative: the tolerance's growth with the motion (see above), in the
            share tests and the split; the reassignment keeps the fixed
            ``threshold_m``. 0: a fixed ``threshold_m`` everywhere.
        split_min_size: the smallest rigid piece the split keeps (>= 3).
        split_hypotheses: 3-point motion hypotheses per piece the split tries; 0:
            a non-rigid cluster is discarded whole.
        rng: the split's random samples (``numpy.random.default_rng(0)`` if None).
        prior_labels: optional (N,) int, the body of an earlier interaction's model
            each feature lies on (-1: none; :func:`prior_labels_from_points`). Two
            clusters that lie on two different earlier bodies (each on the one that
            holds at least half of its features with a prior label, and at least 3)
            were seen to move apart before: they merge only if, besides the share
            test, the smaller one's points stay within ``prior_tolerance_m`` (RMS, over
            its points that its own motion carries) of where the larger one's own
            rigid motion carries them, more than its own motion does. A link that
            turned a few degrees about a hinge beside the static background fits one
            rigid motion with it within the 1 cm tolerance (a rotation about the hinge
            carries both), but not the background's own motion: the planar chain's
            first link at benchmarks/tasks.py seed 8, turned 3.5 deg, 3.9 mm RMS off
            the background's motion (1.0 mm off its own), merged with the background,
            and its child's joint was put on the base. The tolerance is tight because
            the prior says which pairs to doubt; pieces of one earlier body (a door cut
            in two by the min-cut) are never held to it.
        prior_tolerance_m: see ``prior_labels`` (> 0).

    Returns:
        (N,) labels with merged clusters, renumbered 0.. largest first (ties by
        smallest index); -1 entries stay -1.

    Raises:
        ValueError: if ``labels`` does not have one entry per feature.
    """
    labels = np.asarray(labels, dtype=np.int64)
    if labels.shape != (tracks.num_features,):
        raise ValueError(f"labels: expected shape ({tracks.num_features},), got {labels.shape}")
    if prior_labels is not None:
        prior_labels = np.asarray(prior_labels, dtype=np.int64)
        if prior_labels.shape != labels.shape:
            raise ValueError(
                f"prior_labels: expected shape {labels.shape}, got {prior_labels.shape}"
            )
    if not (np.isfinite(prior_tolerance_m) and prior_tolerance_m > 0):
        raise ValueError(f"prior_tolerance_m: expected a distance > 0, got {prior_tolerance_m}")
    if tracks.xyz is None or labels.max(initial=-1) < 1:
        return labels
    known = tracks.valid & np.all(np.isfinite(tracks.xyz), axis=2)
    frames = np.flatnonzero(known.any(axis=0))
    if frames.size < 2:
        return labels
    ref = int(frames[0])
    later = frames[1:]
    pick = np.round(np.linspace(0, later.size - 1, min(int(num_frames), later.size)))
    later = np.unique(later[pick.astype(np.int64)])
    at_ref = known[:, ref]
    x0 = np.nan_to_num(tracks.xyz[:, ref].astype(np.float64))
    kn = known[:, later].T & at_ref[None]  # (K, N)
    xk = np.nan_to_num(tracks.xyz[:, later].astype(np.float64)).transpose(1, 0, 2)
    labels = labels.copy()
    # Points known in no compared frame carry no motion evidence: they neither vote in
    # the share tests nor count as inliers of every motion (which let any cluster of
    # them "fit" every other cluster).
    informative = kn.any(axis=0) & at_ref
    rel = float(relative)

    def fit_share(rows):
        ok = _rigid_motions(x0, xk, kn, rows, threshold_m, rel)[3]
        inf = informative[rows]
        return ok, inf

    def prior_of(rows) -> int | None:
        """The earlier body most of ``rows`` lie on (None: no such body)."""
        if prior_labels is None:
            return None
        p = prior_labels[rows]
        p = p[p >= 0]
        if p.size < 3:
            return None
        values, counts = np.unique(p, return_counts=True)
        k = int(np.argmax(counts))
        return int(values[k]) if counts[k] * 2 >= p.size else None

    def moved_apart(ma, mb) -> bool:
        """Whether the smaller cluster's points leave the larger one's own motion by
        more than ``prior_tolerance_m`` beyond its own."""
        small, large = (ma, mb) if informative[ma].sum() <= informative[mb].sum() else (mb, ma)
        own_motion = _rigid_motions(x0, xk, kn, small, threshold_m, rel)
        carried = small[own_motion[3] & informative[small]]
        if carried.size < 3:
            return False
        other = _rigid_motions(x0, xk, kn, large, threshold_m, rel)
        excess = _rms_under(other, x0, xk, kn, carried) - _rms_under(
            own_motion, x0, xk, kn, carried
        )
        return bool(excess > prior_tolerance_m)

    first = True
    while True:
        ids = [int(c) for c in np.unique(labels) if c >= 0]
        members = {c: np.flatnonzero((labels == c) & at_ref) for c in ids}
        own, evidence = {}, {}
        for c, m in members.items():
            evidence[c] = int(informative[m].sum())
            if m.size >= 3 and evidence[c] > 0:
                ok, inf = fit_share(m)
                own[c] = float(np.mean(ok[inf]))
            else:
                own[c] = 0.0
        if first and min_rigid_share > 0:
            # A cluster most of whose points no rigid motion carries is not one body: it
            # is split into the rigid pieces it holds, and the rest discarded.
            bad = [c for c in ids if evidence[c] >= 3 and own[c] < min_rigid_share]
            next_label = max(ids, default=-1) + 1
            for c in bad:
                rows = np.flatnonzero(labels == c)
                labels[rows] = -1
                pieces = []
                if int(split_hypotheses) > 0:
                    pieces = split_rigid_pieces(
                        x0,
                        xk,
                        kn,
                        members[c],
                        threshold_m=threshold_m,
                        relative=rel,
                        min_size=int(split_min_size),
                        hypotheses=int(split_hypotheses),
                        rng=rng,
                    )
                for piece in pieces:
                    labels[piece] = next_label
                    next_label += 1
            first = False
            if bad:
                continue  # the pieces' own fits and evidence
        best, best_score = None, None
        for i, a in enumerate(ids):
            for b in ids[i + 1 :]:
                ma, mb = members[a], members[b]
                if ma.size < 3 or mb.size < 3:
                    continue
                if evidence[a] >= 3 and evidence[b] >= 3:
                    if own[a] <= 0 or own[b] <= 0:
                        continue
                    ok, inf = fit_share(np.concatenate([ma, mb]))
                    ia, ib = inf[: ma.size], inf[ma.size :]
                    score = min(
                        ok[: ma.size][ia].mean() / own[a], ok[ma.size :][ib].mean() / own[b]
                    )
                    pa, pb = prior_of(ma), prior_of(mb)
                    if (
                        score >= share
                        and pa is not None
                        and pb is not None
                        and pa != pb
                        and moved_apart(ma, mb)
                    ):
                        continue
                else:
                    score = 1.0  # nothing speaks against the pair
                if score >= share and (best_score is None or score > best_score):
                    best, best_score = (a, b), score
        if best is None:
            break
        labels[labels == best[1]] = best[0]
    for _ in range(int(reassign_passes)):
        # The fixed tolerance: a feature moves only to a motion that carries it to
        # within the depth noise (with the relative one, features of clusters that mix
        # two bodies hopped between them: drawers ARI 0.83 -> 0.70).
        labels, changed = _reassign_to_best_fit(x0, xk, kn, labels, at_ref, threshold_m)
        if not changed:
            break
    return _renumber(labels)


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
