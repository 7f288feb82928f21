"""The full interactive-perception system and its interaction loop.

Two Drake diagrams, run by :class:`InteractivePerception`:

* the **world** diagram, simulated: the station (arm, table, object, RGB-D camera), the
  :class:`~systems.feature_tracker.FeatureTracker` (color, depth and label images; the
  arm's pixels are masked by the arm's own render labels) and the
  :class:`~systems.push_controller.PushController`. Its inputs ``command`` (the push) and
  ``interaction`` (the tracker restarts whenever it changes) are exported;
* the **analysis** diagram, never time-stepped during a push:
  :class:`~systems.rigid_body_segmenter.RigidBodySegmenter` ->
  :class:`~systems.shape_motion_estimator.ShapeMotionEstimator` (rgbd or monocular), whose
  ``body_motions`` are exported; then the exported input ``body_motions`` ->
  :class:`~systems.kinematic_structure_estimator.KinematicStructureEstimator` ->
  :class:`~systems.object_model_builder.ObjectModelBuilder`, and the planner slot (a
  :class:`~systems.planners.PlannerSystem`, by default the seeded
  :class:`~systems.planners.RandomPlanner`) reading the kinematic model and the exported
  input ``link_points_W``.

Why two diagrams: the tracks change every camera frame, and every perception output is
computed from them; in one diagram, any periodic consumer (the structure estimator polls
its input) would recompute seconds of analysis at every step. Here the loop runs outside
the simulator, which is simpler to read and to time: one interaction =
``run_interaction``: send the planned command, advance the world until the controller
reports ``done`` (or ``rejected``, or a timeout) and a short settle, read the tracks ONCE,
fix them on the analysis diagram, evaluate each stage once (timed), give the
relabelled body motions to the structure estimator (one update event of its own
simulator accumulates the interaction), and ask the planner for the next push.

Body identity across interactions: the segmenter numbers the bodies of each interaction
afresh. Before the structure estimator sees them, :func:`match_bodies` gives each new
body the id of the body found before whose last known world points it overlaps most (a
one-to-one assignment, Hungarian), or a new id. That is the simplest sound rule with a
static camera and features re-detected every interaction; it lives here because no
component provides it. The same last known points are the segmenter's exported input
``prior_bodies`` (once a body has been seen to move): two clusters on two bodies that
moved apart before merge only under a tighter rigid test (a link nudged a few degrees
beside the background is not absorbed into it; see
:func:`perception.segmentation.merge_rigid_clusters`).

Acting uses perception only: the links' world points come from the features' depth
(camera frame -> world by the station's ``X_WC``) at the end of the last interaction,
keeping only the points above the table inside the workspace box (a static body also
holds the table's and the background's features: aimed at those, a push would hit
the air). Until some body has been seen to move, the links are the *objects seen in
depth*: the depth pixels above the table (arm pixels masked), split into connected
pieces (:func:`object_blobs`), so that two separate objects are two links and a push is
aimed at one of them, not at the gap between them; they are refreshed from depth after
every interaction in which nothing moved. No ground truth is read to act or to
perceive; the loop only *records* each interaction's first label image so that
evaluation (report, tests, benchmarks) can compare with the truth afterwards.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from diagrams.scenario import Scenario
from diagrams.station import MakeStation, Station
from perception.depth_cloud import depth_points_W, fill_hidden, in_workspace, voxel_thin
from perception.evidence import (
    BodyMotions,
    FeatureTracks,
    KinematicModel,
    PushCommand,
    PushOutcome,
)
from perception.kinematics import KinematicsConfig
from perception.registration import kabsch
from perception.segmentation import DEFAULT_PREDICTORS, RGBD_PREDICTORS, SegmentationConfig
from perception.shape_motion import MODES, ShapeMotionConfig
from perception.tracking import TrackerConfig, scene_moved
from planning.push_primitives import PushPrimitiveConfig
from systems.feature_tracker import FeatureTracker
from systems.kinematic_structure_estimator import KinematicStructureEstimator
from systems.object_model_builder import ObjectModelBuilder
from systems.planners import PlannerSystem, RandomPlanner, RandomPlannerConfig, candidate_links
from systems.push_controller import PushController, PushControllerConfig
from systems.rigid_body_segmenter import RigidBodySegmenter
from systems.shape_motion_estimator import ShapeMotionEstimator

__all__ = [
    "AnalysisDiagram",
    "ExploreConfig",
    "InteractionRecord",
    "InteractivePerception",
    "StageTimes",
    "add_world_systems",
    "build_analysis_diagram",
    "build_interactive_perception",
    "dense_links",
    "match_bodies",
    "model_signature",
    "object_blobs",
    "relabel_motions",
    "voxel_thin",
]

_KSE_PERIOD = 0.1


@dataclass(frozen=True, kw_only=True)
class ExploreConfig:
    """Parameters of the interaction loop.

    Fields:
        mode: "rgbd" (metric shape and motion from depth) or "monocular" (up to scale; the
            pushes are still aimed from depth).
        max_pushes: the push budget: interactions whose push the controller carried out
            (a command it refuses, e.g. out of reach, moves nothing and is not counted).
        max_rejected: the loop stops after this many refused commands.
        stable_interactions: stop once this many consecutive interactions left the model's
            structure (bodies moving, joint types, parents) unchanged.
        try_every_link: ... and, when True, once a push was aimed at every link found
            (the static body's part on the object included) since the structure last
            changed: three pushes on one drawer say nothing about the other one.
        track_from: "push": the tracker restarts (fresh features) when the controller
            enters its push phase, so the approach, in which the arm sweeps through the
            camera's view and the object does not move, is neither tracked nor analysed
            (as the recordings of :mod:`diagrams.recording` do); "start": it restarts
            when the interaction starts.
        push_timeout_s: the most simulated time one interaction may take, s (with
            ``park``, ``park_timeout_s`` more: the rise and the way to the parked posture;
            within 20 s a cupboard's 17 cm discovery push, parked, ended before the
            controller was done, and nothing was analysed).
        settle_s: simulated time after the controller reports done, before analysis, s.
        step_s: simulation chunk between checks of the controller, s.
        match_radius_m: a new body's point counts as overlapping an earlier body when
            one of that body's last points is this close, m.
        carry_radius_m, carry_min_motion_m: a body not seen in an interaction whose last
            points lie within ``carry_radius_m`` of a body that moved in it by more than
            ``carry_min_motion_m`` (RMS) may have been carried along (a flap on the box a
            push slid): the next interaction matches it at either place
            (:func:`carried_points`), m.
        min_match_fraction: the least fraction of overlapping points for two bodies to be
            the same body across interactions.
        min_height_m: depth points higher than this above the table form the object
            before anything was segmented, m.
        workspace_min_W, workspace_max_W: the box (world, m) those points must lie in.
        blob_radius_m: depth points closer than this belong to the same object piece
            before anything was segmented, m.
        min_blob_points: object pieces with fewer depth points are ignored (specks).
        dense_link_radius_m: after an analysis, each link is aimed at through the depth
            points above the table whose nearest feature (within this distance, m) is
            one of the link's (:func:`dense_links`): the dense surface shows handles and
            boundaries that a few hundred features miss.
        clearance_voxel_m: each push gives the controller the depth points above the
            table (the objects as the camera sees them when the push starts, the arm
            masked) on its ``object_points`` input, thinned to one point per voxel of
            this size, m, for the descent's clearance; 0 plans the descent blind.
        seed: seed of the planner's and the segmenter's random choices.
        tracker, segmentation, shape_motion, kinematics: the components' parameters.
        primitives: the push primitives (distance, force cap).
        controller: the push controller's parameters.
        park: after each push's retract the arm goes back to the station's initial posture
            (``PushControllerConfig.park_q``, unless that is set), out of the camera's
            view, so that each interaction starts and ends with the object unhidden (a
            closed loop then re-perceives each link from the interaction's first frame to
            its last, :func:`planning.reperception.observe_interaction`); False: the arm
            holds after the retract.
    """

    mode: str = "rgbd"
    max_pushes: int = 10
    max_rejected: int = 10
    stable_interactions: int = 3
    try_every_link: bool = True
    track_from: str = "push"
    push_timeout_s: float = 20.0
    park_timeout_s: float = 10.0
    settle_s: float = 0.3
    step_s: float = 0.1
    match_radius_m: float = 0.015
    carry_radius_m: float = 0.03
    carry_min_motion_m: float = 0.01
    min_match_fraction: float = 0.3
    min_height_m: float = 0.008
    workspace_min_W: tuple[float, float, float] = (0.25, -0.6, -0.01)
    workspace_max_W: tuple[float, float, float] = (1.2, 0.6, 1.0)
    blob_radius_m: float = 0.01
    min_blob_points: int = 30
    dense_link_radius_m: float = 0.04
    clearance_voxel_m: float = 0.01
    seed: int = 0
    tracker: TrackerConfig = TrackerConfig()
    segmentation: SegmentationConfig = SegmentationConfig()
    shape_motion: ShapeMotionConfig = ShapeMotionConfig()
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    primitives: PushPrimitiveConfig = PushPrimitiveConfig()
    controller: PushControllerConfig = field(default_factory=PushControllerConfig)
    park: bool = False

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if int(self.max_pushes) < 1:
            raise ValueError(f"max_pushes: expected >= 1, got {self.max_pushes}")
        if self.track_from not in ("push", "start"):
            raise ValueError(f"track_from: expected 'push' or 'start', got {self.track_from!r}")
        if int(self.max_rejected) < 1:
            raise ValueError(f"max_rejected: expected >= 1, got {self.max_rejected}")
        if int(self.stable_interactions) < 1:
            raise ValueError(f"stable_interactions: expected >= 1, got {self.stable_interactions}")
        for name in (
            "push_timeout_s",
            "park_timeout_s",
            "step_s",
            "match_radius_m",
            "carry_radius_m",
            "carry_min_motion_m",
            "blob_radius_m",
            "dense_link_radius_m",
        ):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: expected a positive number, got {v}")
        if not np.isfinite(self.settle_s) or self.settle_s < 0:
            raise ValueError(f"settle_s: expected >= 0 s, got {self.settle_s}")
        if not 0 < self.min_match_fraction <= 1:
            raise ValueError(
                f"min_match_fraction: expected in (0, 1], got {self.min_match_fraction}"
            )
        if int(self.min_blob_points) < 1:
            raise ValueError(f"min_blob_points: expected >= 1, got {self.min_blob_points}")
        if not np.isfinite(self.clearance_voxel_m) or self.clearance_voxel_m < 0:
            raise ValueError(
                f"clearance_voxel_m: expected a size >= 0 in m, got {self.clearance_voxel_m}"
            )
        if int(self.seed) < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {self.seed}")


@dataclass
class StageTimes:
    """Wall-clock seconds of each stage of one interaction.

    ``analysis_cpu`` and ``simulate_cpu`` are the CPU times (``time.process_time``, all
    of this process's threads) of the perception stages and of the simulation (physics,
    rendering, tracking, control): on a machine shared with other jobs they measure the
    work, where the wall time also counts the waiting for a core.
    """

    simulate: float = 0.0
    simulate_cpu: float = 0.0
    segmentation: float = 0.0
    shape_motion: float = 0.0
    kinematics: float = 0.0
    model: float = 0.0
    planning: float = 0.0
    analysis_cpu: float = 0.0

    @property
    def analysis(self) -> float:
        """The perception part (segmentation to the SDF), s."""
        return self.segmentation + self.shape_motion + self.kinematics + self.model

    def as_dict(self) -> dict[str, float]:
        d = dataclasses.asdict(self)
        d["analysis"] = self.analysis
        return d


@dataclass
class InteractionRecord:
    """What happened in one interaction.

    Attributes:
        index: the interaction's index (0, 1, ...).
        command: the push sent (None: nothing to push).
        phase: the controller's final phase name.
        status: the controller's status (why a push was rejected or cut short).
        sim_time: simulated seconds the interaction took.
        tracks: the interaction's feature tracks.
        labels: (N,) the model body id of each track's feature after relabelling, -1
            when discarded.
        segmentation_message: the segmenter's message.
        model: the accumulated kinematic model after this interaction.
        signature: :func:`model_signature` of that model.
        times: the stage times.
        first_label_image: (H, W) label image when tracking (re)started (only for
            evaluation against ground truth; perception never reads it).
        first_rgb, last_rgb: (H, W, 3) uint8 images when tracking started and at the end.
        last_depth: (H, W) float32 depth image at the end, m (None before an interaction).
        last_arm: (H, W) bool, where the arm shows in the image at the end (from the arm
            bodies' labels: the robot knows its own geometry).
        approach_tracks: with ``track_from="push"``, the tracks of the interaction from its
            start to the push phase (the tracker then restarts; None otherwise).
        moved: whether the push moved anything in view
            (:func:`perception.tracking.scene_moved` on ``tracks``); None when no push
            was made (nothing to push, or the controller refused it).
    """

    index: int
    command: PushCommand | None
    phase: str
    status: str
    sim_time: float
    tracks: FeatureTracks
    labels: np.ndarray
    segmentation_message: str
    model: KinematicModel
    signature: tuple
    times: StageTimes
    first_label_image: np.ndarray | None = None
    first_rgb: np.ndarray | None = None
    last_rgb: np.ndarray | None = None
    last_depth: np.ndarray | None = None
    last_arm: np.ndarray | None = None
    approach_tracks: FeatureTracks | None = None
    moved: bool | None = None


def model_signature(model: KinematicModel) -> tuple:
    """The structure of a model, for the stability test: which bodies move, which joints.

    Returns:
        () for a model that is not ok, else a tuple of the moving body ids and the sorted
        (parent, child, type) of every joint.
    """
    if not model.ok:
        return ()
    moving = tuple(sorted(b.id for b in model.bodies if not b.static))
    joints = tuple(sorted((j.parent, j.child, j.type) for j in model.joints))
    return (moving, joints)


def match_bodies(
    previous: dict[int, np.ndarray],
    new: dict[int, np.ndarray],
    *,
    radius: float = 0.015,
    min_fraction: float = 0.3,
    next_id: int = 0,
) -> dict[int, int]:
    """Gives the bodies of a new interaction the ids of the same bodies seen before.

    Args:
        previous: earlier body id -> (M, 3) its last known points (world, m).
        new: new body index -> (K, 3) its points at the start of the new interaction.
        radius: a new point overlaps a body when one of its points is this close, m.
        min_fraction: least fraction of a new body's points overlapping an earlier body
            for them to be the same.
        next_id: the first id given to a body not seen before (raised past every
            earlier id).

    Returns:
        new body index -> id (one-to-one; unmatched bodies get fresh ids in index order).

    Raises:
        ValueError: for a non-positive radius or a fraction outside (0, 1].
    """
    if not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius: expected a positive distance in m, got {radius}")
    if not 0 < min_fraction <= 1:
        raise ValueError(f"min_fraction: expected in (0, 1], got {min_fraction}")
    new_keys = sorted(new)
    old_keys = sorted(previous)
    score = np.zeros((len(new_keys), len(old_keys)))
    trees = {}
    for j, k in enumerate(old_keys):
        p = np.asarray(previous[k], float)
        p = p[np.isfinite(p).all(axis=1)]
        trees[j] = cKDTree(p) if len(p) else None
    for i, n in enumerate(new_keys):
        q = np.asarray(new[n], float)
        q = q[np.isfinite(q).all(axis=1)]
        if not len(q):
            continue
        for j in range(len(old_keys)):
            if trees[j] is None:
                continue
            d, _ = trees[j].query(q, k=1)
            score[i, j] = float(np.mean(d <= radius))
    mapping: dict[int, int] = {}
    if score.size:
        rows, cols = linear_sum_assignment(-score)
        for r, c in zip(rows, cols, strict=True):
            if score[r, c] >= min_fraction:
                mapping[new_keys[r]] = old_keys[c]
    fresh = max([next_id, *(k + 1 for k in old_keys)])
    for n in new_keys:
        if n not in mapping:
            mapping[n] = fresh
            fresh += 1
    return mapping


def object_blobs(points_W, *, radius: float = 0.01, min_points: int = 30) -> list[np.ndarray]:
    """Splits a point cloud into connected pieces (Euclidean clustering).

    Two points are connected when they are closer than ``radius``; a piece is a connected
    component of that graph (``scipy.sparse.csgraph.connected_components``).

    Args:
        points_W: (N, 3) points, m (non-finite rows are dropped).
        radius: the linking distance, m.
        min_points: pieces with fewer points are dropped.

    Returns:
        The pieces' (M_i, 3) points, largest first (possibly an empty list).

    Raises:
        ValueError: points not (N, 3), a non-positive radius or ``min_points`` < 1.
    """
    p = np.asarray(points_W, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_W: expected an (N, 3) array, got shape {p.shape}")
    if not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius: expected a positive distance in m, got {radius}")
    if int(min_points) < 1:
        raise ValueError(f"min_points: expected >= 1, got {min_points}")
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < int(min_points):
        return []
    pairs = cKDTree(p).query_pairs(float(radius), output_type="ndarray")
    graph = coo_matrix(
        (np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])) if len(pairs) else ([], ([], [])),
        shape=(len(p), len(p)),
    )
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    order = [c for c in np.argsort(-sizes, kind="stable") if sizes[c] >= int(min_points)]
    return [p[labels == c] for c in order]


def dense_links(
    depth_points_W,
    feature_points_W,
    feature_labels,
    *,
    radius: float = 0.04,
    min_points: int = 30,
) -> dict[int, np.ndarray]:
    """Gives each body the dense depth points nearest its features (a Voronoi split).

    The tracked features are a few hundred points per scene; the push primitives aim
    better on the dense surface (a handle's bar, a link's boundary): every depth point
    takes the body of its nearest feature, when that feature is within ``radius``.

    Args:
        depth_points_W: (M, 3) the dense points (e.g. depth pixels above the table), m.
        feature_points_W: (N, 3) the features' positions now, m (non-finite rows are
            ignored).
        feature_labels: (N,) each feature's body id, -1 for none (ignored).
        radius: a depth point farther than this from every feature is left out, m.
        min_points: bodies with fewer dense points are left out.

    Returns:
        body id -> (K, 3) its dense points (only bodies with at least ``min_points``).

    Raises:
        ValueError: for arrays of the wrong shape, a non-positive radius or
            ``min_points`` < 1.
    """
    dense = np.asarray(depth_points_W, dtype=float)
    p = np.asarray(feature_points_W, dtype=float)
    labels = np.asarray(feature_labels)
    if dense.ndim != 2 or dense.shape[1] != 3:
        raise ValueError(f"depth_points_W: expected an (M, 3) array, got shape {dense.shape}")
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"feature_points_W: expected an (N, 3) array, got shape {p.shape}")
    if labels.shape != (p.shape[0],):
        raise ValueError(
            f"feature_labels: expected shape ({p.shape[0]},) like feature_points_W, "
            f"got {labels.shape}"
        )
    if not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius: expected a positive distance in m, got {radius}")
    if int(min_points) < 1:
        raise ValueError(f"min_points: expected >= 1, got {min_points}")
    keep = np.isfinite(p).all(axis=1) & (labels >= 0)
    p, labels = p[keep], labels[keep].astype(np.int64)
    dense = dense[np.isfinite(dense).all(axis=1)]
    if not len(p) or not len(dense):
        return {}
    d, i = cKDTree(p).query(dense, k=1, distance_upper_bound=float(radius))
    near = np.isfinite(d)
    owner = np.full(len(dense), -1, dtype=np.int64)
    owner[near] = labels[i[near]]
    out = {}
    for body in np.unique(labels):
        mine = dense[owner == body]
        if len(mine) >= int(min_points):
            out[int(body)] = mine
    return out


def carried_points(
    unseen: dict[int, np.ndarray],
    start_W: np.ndarray,
    end_W: np.ndarray,
    labels: np.ndarray,
    *,
    radius: float = 0.03,
    min_motion: float = 0.01,
) -> dict[int, np.ndarray]:
    """Where bodies not seen in an interaction may be now, if a body they touch carried them.

    A body's features can all be hidden (occluded, or too few to segment) in the push that
    slides the body it rests on: a flap on a box. Its last known points are then stale, and
    the next interaction would not recognise it. For each such body whose points lie within
    ``radius`` of the start points of a body that moved (its features' start -> end rigid
    transform, :func:`perception.registration.kabsch`, moves them by more than
    ``min_motion`` RMS), both places are kept: its points and the same points moved by that
    transform (the nearest such body's), so that :func:`match_bodies` finds it at either.

    Args:
        unseen: body id -> (M, 3) last known world points of the bodies not seen.
        start_W, end_W: (N, 3) world positions of this interaction's features at their
            first and last valid frames (NaN rows ignored).
        labels: (N,) each feature's body id (-1: discarded).
        radius: how close a body's points must come to a moving body's, m.
        min_motion: the least RMS motion of a body that can carry another, m.

    Returns:
        body id -> points at both places (thinned to one per 4 mm voxel), for the unseen
        bodies that may have been carried.
    """
    start_W = np.asarray(start_W, dtype=float)
    end_W = np.asarray(end_W, dtype=float)
    labels = np.asarray(labels)
    ok = np.isfinite(start_W).all(axis=1) & np.isfinite(end_W).all(axis=1)
    movers = []
    for b in np.unique(labels[labels >= 0]):
        rows = ok & (labels == b)
        if np.count_nonzero(rows) < 6:
            continue
        P, Q = start_W[rows], end_W[rows]
        try:
            R, t = kabsch(P, Q)
        except ValueError:
            continue
        if float(np.sqrt(np.mean(np.sum((P @ R.T + t - P) ** 2, axis=1)))) < min_motion:
            continue
        movers.append((cKDTree(P), R, t))
    out = {}
    for i, p in unseen.items():
        p = np.asarray(p, dtype=float)
        p = p[np.isfinite(p).all(axis=1)]
        if not len(p) or not movers:
            continue
        gaps = [float(tree.query(p, k=1)[0].min()) for tree, _, _ in movers]
        k = int(np.argmin(gaps))
        if gaps[k] <= radius:
            _, R, t = movers[k]
            # Thinned: a body unseen for several pushes must not double its points each time.
            out[int(i)] = voxel_thin(np.vstack([p, p @ R.T + t]), 0.004)
    return out


def relabel_motions(motions: BodyMotions, mapping: dict[int, int]) -> BodyMotions:
    """The same body motions with body indices replaced by ``mapping`` (missing: kept)."""
    bodies = tuple(
        dataclasses.replace(b, body=int(mapping.get(b.body, b.body))) for b in motions.bodies
    )
    return dataclasses.replace(motions, bodies=bodies)


def _first_valid(xyz: np.ndarray, valid: np.ndarray, last: bool) -> np.ndarray:
    """(N, 3) each feature's first (or last) finite 3-D position; NaN when none."""
    ok = valid & np.isfinite(xyz).all(axis=2)
    n, t = ok.shape
    out = np.full((n, 3), np.nan)
    if t == 0:
        return out
    idx = (t - 1 - np.argmax(ok[:, ::-1], axis=1)) if last else np.argmax(ok, axis=1)
    has = ok.any(axis=1)
    out[has] = xyz[np.flatnonzero(has), idx[has]]
    return out


def _to_world(X_WC: np.ndarray, p_C: np.ndarray) -> np.ndarray:
    return p_C @ X_WC[:3, :3].T + X_WC[:3, 3]


@dataclass
class AnalysisDiagram:
    """The perception chain and the planner slot, evaluated once per interaction.

    Attributes:
        diagram: the built diagram; exported inputs ``tracks``, ``prior_bodies``,
            ``body_motions``, ``link_points_W``, ``interaction``; exported outputs
            ``segmentation``, ``body_motions``, ``kinematic_model``, ``sdf``,
            ``sdf_message``, ``command``.
        simulator: its simulator (only advanced to fire the structure estimator's update).
        context: the root context.
        segmenter, shape_motion, kinematics, builder, planner: the systems.
    """

    diagram: object
    simulator: Simulator
    context: object
    segmenter: RigidBodySegmenter
    shape_motion: ShapeMotionEstimator
    kinematics: KinematicStructureEstimator
    builder: ObjectModelBuilder
    planner: PlannerSystem

    def out(self, name: str):
        """Evaluates an exported output port."""
        return self.diagram.GetOutputPort(name).Eval(self.context)

    def fix(self, name: str, value) -> None:
        """Fixes an exported input port to ``value``."""
        self.diagram.GetInputPort(name).FixValue(self.context, value)

    def analyze(self, tracks: FeatureTracks, times: StageTimes | None = None):
        """Segmentation and shape-and-motion of one interaction's tracks, timed.

        Returns:
            (segmentation, body_motions).
        """
        times = times if times is not None else StageTimes()
        self.fix("tracks", tracks)
        c0 = time.process_time()
        t0 = time.perf_counter()
        seg = self.out("segmentation")
        t1 = time.perf_counter()
        motions = self.out("body_motions")
        t2 = time.perf_counter()
        times.segmentation += t1 - t0
        times.shape_motion += t2 - t1
        times.analysis_cpu += time.process_time() - c0
        return seg, motions

    def accumulate(self, motions: BodyMotions, times: StageTimes | None = None):
        """Gives ``motions`` to the structure estimator (one update) and reads the model.

        Returns:
            (kinematic_model, sdf_text, sdf_message).
        """
        times = times if times is not None else StageTimes()
        self.fix("body_motions", motions)
        c0 = time.process_time()
        t0 = time.perf_counter()
        self.simulator.AdvanceTo(self.context.get_time() + _KSE_PERIOD)
        model = self.out("kinematic_model")
        t1 = time.perf_counter()
        sdf = self.out("sdf")
        message = self.out("sdf_message")
        t2 = time.perf_counter()
        times.kinematics += t1 - t0
        times.model += t2 - t1
        times.analysis_cpu += time.process_time() - c0
        return model, sdf, message

    def plan(self, links: dict[int, np.ndarray], interaction: int, times=None, history=()):
        """The planner's command for ``interaction`` given the links' world points and
        the outcomes of the pushes made so far (``PushOutcome``s)."""
        times = times if times is not None else StageTimes()
        t0 = time.perf_counter()
        self.fix("link_points_W", links)
        self.fix("interaction", int(interaction))
        self.fix("push_history", tuple(history))
        command = self.out("command")
        times.planning += time.perf_counter() - t0
        return command


def build_analysis_diagram(
    *, config: ExploreConfig | None = None, planner: PlannerSystem | None = None
) -> AnalysisDiagram:
    """Builds the analysis diagram (see the module docstring).

    Args:
        config: the parameters (mode, seed, component configs).
        planner: the planner in the slot; None: a :class:`RandomPlanner` seeded with
            ``config.seed``.

    Raises:
        ValueError: for a planner that is not a ``PlannerSystem``.
    """
    config = config or ExploreConfig()
    if planner is None:
        planner = RandomPlanner(
            config=RandomPlannerConfig(seed=config.seed, primitives=config.primitives)
        )
    if not isinstance(planner, PlannerSystem):
        raise ValueError(f"planner: expected a PlannerSystem, got {type(planner).__name__}")
    builder = DiagramBuilder()
    # rgbd: the six image predictors and the metric 3-D rigid-motion predictor.
    predictors = RGBD_PREDICTORS if config.mode == "rgbd" else DEFAULT_PREDICTORS
    seg = builder.AddSystem(
        RigidBodySegmenter(predictors=predictors, config=config.segmentation, seed=config.seed)
    )
    seg.set_name("rigid_body_segmenter")
    sme = builder.AddSystem(ShapeMotionEstimator(mode=config.mode, config=config.shape_motion))
    sme.set_name("shape_motion_estimator")
    kse = builder.AddSystem(
        KinematicStructureEstimator(period=_KSE_PERIOD, config=config.kinematics)
    )
    kse.set_name("kinematic_structure_estimator")
    omb = builder.AddSystem(ObjectModelBuilder(name="model"))
    omb.set_name("object_model_builder")
    planner = builder.AddSystem(planner)
    planner.set_name("planner")
    tracks_in = builder.ExportInput(seg.GetInputPort("tracks"), "tracks")
    builder.ExportInput(seg.GetInputPort("prior_bodies"), "prior_bodies")
    builder.ConnectInput(tracks_in, sme.GetInputPort("tracks"))
    builder.Connect(seg.GetOutputPort("segmentation"), sme.GetInputPort("segmentation"))
    builder.ExportOutput(seg.GetOutputPort("segmentation"), "segmentation")
    builder.ExportOutput(sme.GetOutputPort("body_motions"), "body_motions")
    builder.ExportInput(kse.GetInputPort("body_motions"), "body_motions")
    builder.Connect(kse.GetOutputPort("kinematic_model"), omb.GetInputPort("kinematic_model"))
    builder.Connect(kse.GetOutputPort("kinematic_model"), planner.GetInputPort("kinematic_model"))
    builder.ExportInput(planner.GetInputPort("link_points_W"), "link_points_W")
    builder.ExportInput(planner.GetInputPort("interaction"), "interaction")
    builder.ExportInput(planner.GetInputPort("push_history"), "push_history")
    builder.ExportOutput(kse.GetOutputPort("kinematic_model"), "kinematic_model")
    builder.ExportOutput(omb.GetOutputPort("sdf"), "sdf")
    builder.ExportOutput(omb.GetOutputPort("message"), "sdf_message")
    builder.ExportOutput(planner.GetOutputPort("command"), "command")
    diagram = builder.Build()
    diagram.set_name("analysis")
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    result = AnalysisDiagram(
        diagram=diagram,
        simulator=simulator,
        context=context,
        segmenter=seg,
        shape_motion=sme,
        kinematics=kse,
        builder=omb,
        planner=planner,
    )
    result.fix("body_motions", BodyMotions(bodies=(), t=np.zeros(0), mode=config.mode))
    result.fix("prior_bodies", {})
    result.fix("link_points_W", {})
    result.fix("interaction", 0)
    result.fix("push_history", ())
    simulator.Initialize()
    return result


class InteractivePerception:
    """The whole system: the simulated world, the perception chain, the planner, the loop.

    Build one with :func:`build_interactive_perception`; then either call :meth:`run`
    (interactions until the model is stable or the budget is spent) or
    :meth:`run_interaction` step by step.

    Attributes:
        station: the built station.
        config: the loop parameters.
        world: the world diagram (station + tracker + controller).
        simulator: the world's simulator.
        analysis: the :class:`AnalysisDiagram`.
        records: one :class:`InteractionRecord` per interaction run.
        model: the accumulated kinematic model.
        sdf: the SDFormat text of the model ("" while there is none).
        link_points_W: body id -> (N, 3) world points of each link now.
        stop_reason: why :meth:`run` stopped ("" before).
    """

    def __init__(
        self,
        station: Station,
        world,
        tracker: FeatureTracker,
        controller: PushController,
        analysis: AnalysisDiagram,
        config: ExploreConfig,
    ):
        self.station = station
        self.world = world
        self.tracker = tracker
        self.controller = controller
        self.analysis = analysis
        self.config = config
        self.simulator = Simulator(world)
        self.context = self.simulator.get_mutable_context()
        world.GetInputPort("command").FixValue(self.context, None)
        world.GetInputPort("object_points").FixValue(self.context, None)
        world.GetInputPort("interaction").FixValue(self.context, 0)
        self.simulator.Initialize()
        # The camera's images are blank until its first ticks: let it see the scene.
        self.simulator.AdvanceTo(2.5 / station.camera.fps)
        self.records: list[InteractionRecord] = []
        self.model: KinematicModel = analysis.out("kinematic_model")
        self.sdf = ""
        self.sdf_message = ""
        self.link_points_W: dict[int, np.ndarray] = {}
        self._match_points_W: dict[int, np.ndarray] = {}
        self.stop_reason = ""
        self._seen_depth: np.ndarray | None = None  # clearance_points' memory, m
        self._next_id = 0
        self._stable = 0
        self._tried: set[int] = set()
        self._analysed = False
        self._arm_labels = np.array(
            sorted(int(b) for b in station.plant.GetBodyIndices(station.arm)), dtype=np.int64
        )

    # --- reading the world -------------------------------------------------------------
    def _station_out(self, name: str):
        ctx = self.station.diagram.GetMyContextFromRoot(self.context)
        return self.station.diagram.GetOutputPort(name).Eval(ctx)

    def rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 current camera color image."""
        image = self._station_out(f"{self.station.camera.name}.rgb_image")
        return np.array(image.data)[:, :, :3].copy()

    def label_image(self) -> np.ndarray:
        """(H, W) int current label image (for evaluation and arm masking only)."""
        image = self._station_out(f"{self.station.camera.name}.label_image")
        return np.array(image.data)[:, :, 0].astype(np.int64)

    def depth_points_W(self) -> np.ndarray:
        """(M, 3) world points of the depth pixels above the table inside the workspace.

        The arm's pixels are masked (its own render labels); this is how the object is
        found before anything has been segmented.
        """
        depth, arm = self._depth_and_arm()
        return self._back_project(np.where(arm, np.nan, depth))

    def _depth_and_arm(self) -> tuple[np.ndarray, np.ndarray]:
        """The depth image now (H, W), m, and where it shows the arm (H, W) bool."""
        cam = self.station.camera
        depth = np.array(self._station_out(f"{cam.name}.depth_image").data)[:, :, 0]
        return depth, np.isin(self.label_image(), self._arm_labels)

    def _back_project(self, depth: np.ndarray) -> np.ndarray:
        """World points of the finite positive pixels of ``depth`` in the workspace."""
        cam = self.station.camera
        p_W = depth_points_W(depth, cam.K, np.asarray(cam.X_WC))
        return p_W[self._in_workspace(p_W)]

    def clearance_points(self) -> np.ndarray | None:
        """The objects' points for the controller's descent clearance now, thinned to one
        per ``config.clearance_voxel_m`` voxel; None when that is 0 (plan blind).

        The depth points above the table, where the pixels the arm hides now take the
        depth last seen there without the arm (at an earlier call), and the points where
        the last interaction's tracked features were last seen: an arm parked in front of
        a door's top edge after a retract would otherwise hide the very part the next
        approach must rise over. A remembered point is where the surface was when last
        seen; if it has moved since, the approach only rises higher than it needs to.
        """
        if self.config.clearance_voxel_m <= 0:
            return None
        depth, arm = self._depth_and_arm()
        filled, self._seen_depth = fill_hidden(depth, arm, self._seen_depth)
        points = [self._back_project(filled), self._last_feature_points_W()]
        return voxel_thin(np.concatenate(points), self.config.clearance_voxel_m)

    def _last_feature_points_W(self) -> np.ndarray:
        """(M, 3) world points where the last interaction's features were last seen (in
        the workspace): they saw a moving link all along its push, while the arm low at
        the contact hid little of it."""
        if not self.records:
            return np.zeros((0, 3))
        tracks = self.records[-1].tracks
        if tracks.xyz is None or tracks.X_WC is None or tracks.num_frames == 0:
            return np.zeros((0, 3))
        p_W = _to_world(tracks.X_WC, _first_valid(tracks.xyz, tracks.valid, last=True))
        return p_W[self._in_workspace(p_W)]

    def _in_workspace(self, p_W: np.ndarray) -> np.ndarray:
        """(N,) whether each world point is above the table inside the workspace box."""
        c = self.config
        return in_workspace(p_W, c.workspace_min_W, c.workspace_max_W, c.min_height_m)

    def object_links(self) -> dict[int, np.ndarray]:
        """The objects seen in depth now, as links: id -> (M, 3) world points.

        The depth points above the table (:meth:`depth_points_W`) split into connected
        pieces (:func:`object_blobs`), largest first, ids 0, 1, ... The linking distance
        is ``config.blob_radius_m``, or three pixels' footprint at the points' median
        distance from the camera when that is larger (small images).
        """
        points = self.depth_points_W()
        blobs = object_blobs(
            points, radius=self._blob_radius(points), min_points=self.config.min_blob_points
        )
        return {i: b for i, b in enumerate(blobs)}

    def _blob_radius(self, points_W: np.ndarray) -> float:
        """``config.blob_radius_m``, or three pixels' footprint at the points' median
        distance from the camera when that is larger."""
        cam = self.station.camera
        radius = self.config.blob_radius_m
        if len(points_W):
            X_WC = np.asarray(cam.X_WC)
            distance = float(np.median(np.linalg.norm(points_W - X_WC[:3, 3], axis=1)))
            radius = max(radius, 3.0 * distance / float(cam.K[0, 0]))
        return radius

    def _phase(self) -> str:
        ctx = self.controller.GetMyContextFromRoot(self.context)
        return self.controller.GetOutputPort("phase_name").Eval(ctx)

    def _status(self) -> str:
        ctx = self.controller.GetMyContextFromRoot(self.context)
        return str(self.controller.GetOutputPort("status").Eval(ctx))

    # --- the loop ----------------------------------------------------------------------
    def plan_next(self, times: StageTimes | None = None) -> PushCommand | None:
        """The planner's command for the next interaction (links found so far)."""
        if not self.link_points_W:
            self._use_object_links()
        return self.analysis.plan(
            dict(self.link_points_W), len(self.records), times, self.push_history
        )

    @property
    def push_history(self) -> tuple[PushOutcome, ...]:
        """The pushes asked for so far: whether each moved anything, or was refused."""
        out = []
        for r in self.records:
            if r.command is None:
                continue
            if r.phase == "rejected":
                out.append(PushOutcome(command=r.command, moved=False, refused=True))
            elif r.moved is not None:
                out.append(PushOutcome(command=r.command, moved=r.moved))
        return tuple(out)

    def run_interaction(
        self,
        command: PushCommand | None = None,
        *,
        extra_object_points=None,
        times: StageTimes | None = None,
    ) -> InteractionRecord:
        """Runs one interaction: plan (unless given), push, analyse, accumulate.

        Args:
            command: the push to make; None asks the planner.
            extra_object_points: (M, 3) world points added to the controller's clearance
                cloud (:meth:`clearance_points`) for this push, e.g. a discovered model's
                links where the camera cannot see them; None: none.
            times: the interaction's stage times so far (e.g. the planning that chose
                ``command``), added to; None: fresh.

        Returns:
            The :class:`InteractionRecord` (also appended to ``records``).
        """
        cfg = self.config
        k = len(self.records)
        times = times if times is not None else StageTimes()
        if command is None:
            command = self.plan_next(times)
        world_in = self.world.GetInputPort
        # Tracker restarts: 2k+1 at the start, 2k+2 when the push phase begins.
        world_in("interaction").FixValue(self.context, 2 * k + 1)
        first_labels = self.label_image()
        first_rgb = self.rgb()
        t_start = self.context.get_time()
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        phase, status = "idle", "no command"
        approach_tracks = None
        if command is not None:
            points = self.clearance_points()
            if points is not None and extra_object_points is not None:
                extra = np.asarray(extra_object_points, dtype=float).reshape(-1, 3)
                points = np.concatenate([points, extra[np.isfinite(extra).all(axis=1)]])
            world_in("object_points").FixValue(self.context, points)
            world_in("command").FixValue(self.context, command)
            min_time = 2 * cfg.controller.update_period
            waiting = cfg.track_from == "push"
            frame = 1.0 / float(self.station.camera.fps)
            timeout = cfg.push_timeout_s + (cfg.park_timeout_s if cfg.park else 0.0)
            while self.context.get_time() - t_start < timeout:
                step = min(cfg.step_s, frame) if waiting else cfg.step_s
                self.simulator.AdvanceTo(self.context.get_time() + step)
                phase = self._phase()
                if waiting and phase in ("push", "retract", "done"):
                    waiting = False
                    # What was tracked in the approach, before the restart (a closed loop
                    # re-perceives a joint the approach brushed from it).
                    approach_tracks = self.tracker.GetOutputPort("tracks").Eval(
                        self.tracker.GetMyContextFromRoot(self.context)
                    )
                    world_in("interaction").FixValue(self.context, 2 * k + 2)
                    first_labels = self.label_image()
                    first_rgb = self.rgb()
                if phase in ("done", "rejected") and self.context.get_time() - t_start > min_time:
                    break
            status = self._status()
            self.simulator.AdvanceTo(self.context.get_time() + cfg.settle_s)
        else:
            self.simulator.AdvanceTo(self.context.get_time() + max(cfg.settle_s, 0.2))
        times.simulate = time.perf_counter() - wall0
        times.simulate_cpu = time.process_time() - cpu0
        tracker_ctx = self.tracker.GetMyContextFromRoot(self.context)
        tracks = self.tracker.GetOutputPort("tracks").Eval(tracker_ctx)
        labels = np.full(tracks.num_features, -1, dtype=np.int64)
        seg_message = ""
        analysed = phase == "done" and tracks.num_features > 0 and tracks.num_frames >= 2
        if analysed:
            self.analysis.fix("prior_bodies", self.prior_bodies())
            seg, motions = self.analysis.analyze(tracks, times)
            seg_message = seg.message
            motions, labels = self._relabel(tracks, seg, motions)
            model, sdf, message = self.analysis.accumulate(motions, times)
            self.model = model
            if sdf:
                self.sdf = sdf
            self.sdf_message = message
            self._update_links(tracks, labels)
        signature = model_signature(self.model)
        previous = self.records[-1].signature if self.records else None
        if analysed:  # a rejected push or an empty interaction says nothing either way
            self._stable = self._stable + 1 if (signature and signature == previous) else 0
        if signature != previous:
            self._tried = set()  # new links, or new evidence about them: try them all again
        elif command is not None:
            self._tried.add(int(command.link))
        last_depth, last_arm = self._depth_and_arm()
        record = InteractionRecord(
            index=k,
            command=command,
            phase=phase,
            status=status,
            sim_time=self.context.get_time() - t_start,
            tracks=tracks,
            approach_tracks=approach_tracks,
            labels=labels,
            segmentation_message=seg_message,
            model=self.model,
            signature=signature,
            times=times,
            first_label_image=first_labels,
            first_rgb=first_rgb,
            last_rgb=self.rgb(),
            last_depth=np.asarray(last_depth, dtype=np.float32),
            last_arm=last_arm,
            moved=scene_moved(tracks) if command is not None and phase == "done" else None,
        )
        self.records.append(record)
        return record

    def prior_bodies(self) -> dict[int, np.ndarray]:
        """The segmenter's prior: each body of the model so far -> the world points where
        its features were last seen; empty until an interaction has shown a moving body
        (before that the bodies are only the objects seen in depth, which say nothing about
        what moves apart)."""
        if not (self._analysed and self.model.ok and any(not b.static for b in self.model.bodies)):
            return {}
        return {int(k): np.asarray(v) for k, v in self._match_points_W.items()}

    def _relabel(self, tracks: FeatureTracks, seg, motions: BodyMotions):
        """Maps this interaction's body indices onto the ids of the bodies seen before."""
        labels = np.full(tracks.num_features, -1, dtype=np.int64)
        if tracks.xyz is None or tracks.X_WC is None:
            mapping = {b.body: b.body for b in motions.bodies}
        else:
            start = _to_world(tracks.X_WC, _first_valid(tracks.xyz, tracks.valid, last=False))
            new = {b.body: start[b.feature_rows] for b in motions.bodies}
            mapping = match_bodies(
                self._match_points_W or self.link_points_W,
                new,
                radius=self.config.match_radius_m,
                min_fraction=self.config.min_match_fraction,
                next_id=self._next_id,
            )
        if mapping:
            self._next_id = max(self._next_id, max(mapping.values()) + 1)
        rows = {int(fid): r for r, fid in enumerate(tracks.ids)}
        for fid, lab in zip(seg.feature_ids, seg.labels, strict=True):
            r = rows.get(int(fid))
            if r is not None and lab >= 0:
                labels[r] = mapping.get(int(lab), int(lab))
        return relabel_motions(motions, mapping), labels

    def _use_object_links(self) -> None:
        """Links = the objects seen in depth (nothing has been seen to move yet)."""
        links = self.object_links()
        if links:
            self.link_points_W = links
            self._match_points_W = dict(links)
            self._next_id = max(self._next_id, max(links) + 1)

    def _update_links(self, tracks: FeatureTracks, labels: np.ndarray) -> None:
        """The links' world points now: each body's features at their last depth.

        Two sets: every feature of each body (``_match_points_W``, to recognise the
        bodies in the next interaction, whose static body holds table features too) and
        the points to aim pushes at (``link_points_W``): the largest connected piece
        (:func:`object_blobs`) of the depth points above the table in the workspace
        nearest each body's features (:func:`dense_links`), or, for a body with too few
        of those, its features there. While the model has no moving
        body, the links stay the objects seen in depth (:meth:`object_links`), refreshed
        now.
        """
        if not (self.model.ok and any(not b.static for b in self.model.bodies)):
            self._use_object_links()
            return
        if tracks.xyz is None or tracks.X_WC is None:
            return
        end = _to_world(tracks.X_WC, _first_valid(tracks.xyz, tracks.valid, last=True))
        every, on_object = {}, {}
        inside = self._in_workspace(end)
        for body in np.unique(labels[labels >= 0]):
            mine = labels == body
            p = end[mine & np.isfinite(end).all(axis=1)]
            if len(p):
                every[int(body)] = p
            q = end[mine & inside]
            if len(q):
                on_object[int(body)] = q
        # Aim at the dense surface: the depth points above the table, each given the body
        # of its nearest feature seen in the last frame (features lost earlier may be
        # stale: the link moved on without them).
        now = tracks.valid[:, -1] & np.isfinite(end).all(axis=1) & (labels >= 0)
        if np.count_nonzero(now) < 3:
            now = np.isfinite(end).all(axis=1) & (labels >= 0)
        dense = dense_links(
            self.depth_points_W(),
            end[now],
            labels[now],
            radius=self.config.dense_link_radius_m,
            min_points=self.config.min_blob_points,
        )
        for b, q in dense.items():
            # A body's largest connected piece: the static body's part on the object,
            # not the distractors standing apart (a push aimed between them hits air).
            pieces = object_blobs(
                q, radius=self._blob_radius(q), min_points=self.config.min_blob_points
            )
            if b in on_object and pieces:
                on_object[b] = pieces[0]
        if every:
            # Bodies not seen in this interaction keep their last known points (and, when
            # a body they touch moved, where it would have carried them); the
            # pre-segmentation objects (seen in depth) are replaced.
            if self._analysed:
                kept = {i: p for i, p in self._match_points_W.items() if i not in every}
                start = _to_world(tracks.X_WC, _first_valid(tracks.xyz, tracks.valid, last=False))
                kept.update(
                    carried_points(
                        kept,
                        start,
                        end,
                        labels,
                        radius=self.config.carry_radius_m,
                        min_motion=self.config.carry_min_motion_m,
                    )
                )
                kept_links = {i: p for i, p in self.link_points_W.items() if i not in every}
            else:
                kept, kept_links = {}, {}
            self._analysed = True
            self._match_points_W = {**kept, **every}
            self.link_points_W = {**kept_links, **on_object}

    @property
    def pushes_made(self) -> int:
        """Interactions whose push the controller carried out (not refused)."""
        return sum(1 for r in self.records if r.command is not None and r.phase != "rejected")

    @property
    def rejected_count(self) -> int:
        """Commands the controller refused."""
        return sum(1 for r in self.records if r.command is not None and r.phase == "rejected")

    @property
    def stable_count(self) -> int:
        """How many consecutive interactions ended with an unchanged model structure."""
        return self._stable

    @property
    def untried_links(self) -> list[int]:
        """The links (with enough points to push) no command was aimed at since the
        model's structure last changed, sorted."""
        links = candidate_links(self.model, self.link_points_W, movable_only=False)
        return [i for i in links if i not in self._tried]

    def _explored(self) -> bool:
        """The stop test: the structure unchanged for ``stable_interactions``, and (with
        ``try_every_link``) every link tried since it last changed."""
        cfg = self.config
        if self._stable < cfg.stable_interactions:
            return False
        return not (cfg.try_every_link and self.untried_links)

    def run(
        self, *, on_interaction: Callable[[InteractionRecord], None] | None = None
    ) -> list[InteractionRecord]:
        """Interactions until the model is stable, the budget is spent, or nothing to push.

        Stable: the structure unchanged for ``config.stable_interactions`` interactions
        and (``config.try_every_link``) a command aimed at every link since it changed.

        The budget counts the pushes made (:attr:`pushes_made`); a refused command costs
        an interaction but no push, and ``config.max_rejected`` refusals end the loop.

        Args:
            on_interaction: called after each interaction with its record (progress).

        Returns:
            The records of every interaction run (also in ``records``).
        """
        cfg = self.config
        while self.pushes_made < cfg.max_pushes:
            if self.rejected_count >= cfg.max_rejected:
                self.stop_reason = f"{cfg.max_rejected} commands refused by the controller"
                break
            times = StageTimes()
            command = self.plan_next(times)
            if command is None:
                self.stop_reason = f"nothing to push ({self.analysis.planner.last_message})"
                break
            record = self.run_interaction(command, times=times)
            if on_interaction is not None:
                on_interaction(record)
            if self._explored():
                self.stop_reason = f"model unchanged for {cfg.stable_interactions} interactions"
                if cfg.try_every_link:
                    self.stop_reason += ", every link tried"
                break
        if not self.stop_reason:
            self.stop_reason = f"push budget of {cfg.max_pushes} spent"
        return self.records


def add_world_systems(
    builder: DiagramBuilder, station: Station, config: ExploreConfig
) -> tuple[FeatureTracker, PushController]:
    """Adds the station, a feature tracker on its camera and a push controller on its arm.

    Connected: the camera's color, depth and label images to the tracker (the arm's bodies
    masked), the arm's state to the controller and its torque to the arm. Left for the
    caller: the controller's ``command`` and ``object_points`` and the tracker's
    ``interaction`` inputs.

    Returns:
        ``(tracker, controller)``, named "feature_tracker" and "push_controller".
    """
    cam = station.camera
    arm_labels = [int(b) for b in station.plant.GetBodyIndices(station.arm)]
    builder.AddSystem(station.diagram)
    tracker = builder.AddSystem(
        FeatureTracker(
            cam.K,
            period_s=1.0 / cam.fps,
            config=config.tracker,
            arm_labels=arm_labels,
            X_WC=np.asarray(cam.X_WC),
        )
    )
    tracker.set_name("feature_tracker")
    controller_config = config.controller
    if config.park and controller_config.park_q is None:
        controller_config = dataclasses.replace(
            controller_config, park_q=tuple(float(v) for v in station.arm_q0())
        )
    controller = builder.AddSystem(
        PushController(station.plant, station.arm, config=controller_config)
    )
    controller.set_name("push_controller")
    sd = station.diagram
    for image in ("rgb", "depth", "label"):
        port = "color_image" if image == "rgb" else f"{image}_image"
        builder.Connect(sd.GetOutputPort(f"{cam.name}.{image}_image"), tracker.GetInputPort(port))
    builder.Connect(sd.GetOutputPort("arm.state"), controller.GetInputPort("arm.state"))
    builder.Connect(controller.GetOutputPort("torque"), sd.GetInputPort("arm.torque"))
    return tracker, controller


def build_interactive_perception(
    scenario: Scenario,
    *,
    config: ExploreConfig | None = None,
    planner: PlannerSystem | None = None,
    meshcat=None,
) -> InteractivePerception:
    """Builds the station, the tracker, the controller, the analysis chain and the planner.

    Args:
        scenario: the station scenario (object, camera; its camera rate is the tracker's).
        config: the loop parameters.
        planner: the planner in the slot (None: the seeded :class:`RandomPlanner`).
        meshcat: a Meshcat to visualize into, or None.

    Returns:
        The :class:`InteractivePerception`, initialized, the arm at rest.

    Raises:
        ValueError: a bad scenario, config or planner.
    """
    config = config or ExploreConfig()
    if not isinstance(config, ExploreConfig):
        raise ValueError(f"config: expected an ExploreConfig, got {type(config).__name__}")
    station = MakeStation(scenario, meshcat=meshcat)
    builder = DiagramBuilder()
    tracker, controller = add_world_systems(builder, station, config)
    builder.ExportInput(controller.GetInputPort("command"), "command")
    builder.ExportInput(controller.GetInputPort("object_points"), "object_points")
    builder.ExportInput(tracker.GetInputPort("interaction"), "interaction")
    builder.ExportOutput(tracker.GetOutputPort("tracks"), "tracks")
    world = builder.Build()
    world.set_name("interactive_perception_world")
    analysis = build_analysis_diagram(config=config, planner=planner)
    return InteractivePerception(station, world, tracker, controller, analysis, config)
