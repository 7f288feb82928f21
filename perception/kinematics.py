"""The kinematic structure of the perceived bodies (thesis chapter 9, sections 9.2.3-9.2.4).

:func:`estimate_kinematic_structure` turns the ``BodyMotions`` of one interaction into a
``KinematicModel``:

1. bodies that are not ok, have fewer than 6 points or are collinear are left out (the
   message says so);
2. the root is the body that moves least; when it did not move at all (RMS displacement
   below the static threshold) it is the static background: ``root`` = its id and
   ``static=True``. Otherwise no body is static and the root is the world (``-1``). Every
   other body that did not move is static too;
3. every pair of bodies is fitted with :func:`perception.joint_fitting.fit_joint`;
4. over-segmentation is corrected: bodies found rigidly connected (they moved, and moved
   together) are merged - union-find over the rigid pairs; the merged body takes the
   *smallest* id of its pieces, its points are the union - and the pairs are fitted again,
   until no rigid pair is left (:attr:`StructureEstimate.merged` lists the pieces);
5. the kinematic tree is the maximum spanning tree (networkx) over the pairs whose type is
   not "disconnected", weighted by the winning confidence less up to
   ``static_parent_window`` when the pair's bodies, or its hinge and its bodies, are apart
   (``touch_distance_m``); it is rooted at the root (or, in a component without it, at
   its hub: the body with most joints, then the largest), and every tree edge is fitted
   again parent -> child so that axes, points and ``q`` are the child's motion relative
   to the parent. For the tree
   all static bodies are one group (they are all fixed); a moving body attached to that
   group hangs from the static body with the best relation to it, and on a near-tie
   (within 0.05) from the one it touches;
6. a component that is not connected to the root is a free body (group): its top body
   carries a "disconnected" joint to the root (with the pair's confidences, or all zeros
   when that pair had too little evidence for a fit); a static body other than the root carries a
   "rigid" joint to it with all-zero confidences (no motion was observed, so there is no
   evidence either way - it is simply fixed);
7. monocular input (``mode="monocular"``): each tree edge's relative scale ``k`` is applied
   to the child's subtree so that the whole tree shares the root's scale
   (``scale_known=False`` in the model). A body whose motion is exactly the identity (a
   static body seen by the static camera, :mod:`perception.sfm`) has no observable depth,
   so neither is the relative scale of a body jointed to it: such pairs are fitted with
   ``k = 1`` (the child keeps its own gauge, mean depth 1, which is also the static body's
   points' depth); independently moving children of the static body are each up to their
   own scale.

Frames: the model's points, axes and points on axes are in the camera frame of the first
frame, or in the world frame when ``BodyMotions.X_WC`` is known (``frame="world"``).

:func:`update_kinematic_model` accumulates evidence over interactions. The rule, and why:
observed relative motion is positive evidence of a degree of freedom, while the absence of
relative motion in one push only says that the push did not actuate that joint. So, per
child body (bodies are matched by id, as the segmenter keeps them): a revolute or prismatic
joint found in the new interaction replaces the old one (its geometry is in the current
configuration) and its observed range is widened by the old range, and so does a
"disconnected" joint between the same two bodies found with evidence (relative motion that
no joint explains); a joint found "rigid" (or "disconnected" from another parent or
without evidence) now does *not* erase an old revolute/prismatic joint, even when the new
tree hangs the child from another parent (a push that does not actuate a joint says nothing
about it, and the tree of such a push is free to attach the unmoved child to any static
body): the old joint is kept with its old parent, moved into the new configuration when
that parent is static (identity) or from shared feature ids when it moved, else kept with
its earlier geometry and a note; it is only replaced by new evidence of motion (a revolute
or prismatic joint of the child found now), and never kept where it would close a cycle.
A "disconnected" joint (a free body: it slid on its own) is kept the same way, also when a
later push leaves that body still and the new tree makes it the root (a cabinet standing on
the table is then free in the world, not the world).
Two pushes can also contradict a joint: a revolute (prismatic) joint of the same child on
the same parent (or on a static body both times) found again with an axis more than
``consistency_angle_deg`` from the earlier one, or a revolute axis line more than
``consistency_offset_m`` from it (metric models), is no joint: a free box or toy engine
pushed across the table turns about a nearly fixed pivot in each push, which looks
revolute, but about a different pivot in the next (thesis section 10.4: more pushes show a
free body is disconnected). The pair becomes "disconnected", with that ``evidence``, and
stays so: a later push that again looks like a single joint is one more such push.
Before that, the new interaction's own tree is built knowing the model so far
(``previous``): a revolute or prismatic joint of it on a static body, whose pair this push's
free fit calls something else, is fitted once more with its own axis, one coordinate per
frame (:func:`explain_by_joint`); when that explains the child's motion (within
``hypothesis_tolerance_m``) it competes for the tree with its earlier confidence. A push
that turns a link a few degrees shows arcs of a few millimetres, through which no circle
fit is sure (the free fit said "disconnected" and, accumulated, that would have freed the
joint), while its known axis fits them exactly; and the link's child is then hung from the
link, not from the background whose motion the link's barely differs from.
Bodies not seen in the new interaction are kept as they were. Re-running on concatenated
evidence instead would need the same features tracked across interactions, which the
tracks do not guarantee.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

from perception.evidence import (
    BodyMotions,
    DiscoveredBody,
    DiscoveredJoint,
    KinematicModel,
)
from perception.joint_fitting import (
    JointFit,
    JointFittingConfig,
    body_poses,
    fit_joint,
    relative_trajectories,
)
from perception.registration import kabsch

__all__ = [
    "JointExplanation",
    "KinematicsConfig",
    "StructureEstimate",
    "analyze_kinematic_structure",
    "estimate_kinematic_structure",
    "explain_by_joint",
    "merge_kinematic_models",
    "update_kinematic_model",
]


@dataclass(frozen=True, kw_only=True)
class KinematicsConfig:
    """Parameters of the structure estimate.

    Fields:
        joint_fitting: the pairwise fit parameters (thesis values).
        static_motion: a body whose largest RMS displacement is below this (metres, RGB-D
            only) is static.
        static_motion_fraction: ... or below this fraction of its extent (any mode).
        to_world: express the model in the world frame when ``X_WC`` is known.
        max_merge_rounds: bound on the merge / re-fit rounds.
        static_parent_window: confidences within this of the best count as ties when
            choosing which static body a moving body's joint is on (the nearest wins).
        touch_distance_m: in the kinematic tree a pair of bodies whose points come no
            closer than twice this (first frame, metres), or whose revolute axis passes
            no closer than that to their points, loses ``static_parent_window`` of its
            weight, pro rata from this distance on (sparse features leave touching
            bodies' points up to a few cm apart: the elevator's frame and doors 0.9-3.2
            cm): a joint joins bodies in contact, so on a near-tie the touching pair wins
            (a planar chain bent at both joints: the end links' relative motion, a small
            turn and a shift, fitted a revolute joint as well as the adjacent links did,
            about an axis 0.12-0.37 m from both, and the tree hung the last link from the
            first; a few features mislabelled across the links bring the point sets
            themselves within 1 cm). 0: off.
        hypothesis_tolerance_m: with the model so far given (``previous`` of
            :func:`analyze_kinematic_structure`), a revolute or prismatic joint of it on a
            static body, whose two bodies this push's fit calls something else (a turn
            of a few degrees fits no circle: "disconnected"), is kept in the tree when
            its own axis explains the push: the child's motion relative to the parent,
            fitted as one coordinate of that joint per frame, stays within this (RMS,
            metres) of the best free rigid motion's fit (see
            :func:`explain_by_joint`). 0: off.
        consistency_angle_deg, consistency_offset_m: two interactions' revolute or
            prismatic fits of the same joint whose axes differ by more than this angle, or
            (revolute, metric) whose axis lines are farther apart than this, contradict
            each other: the pair is disconnected (see the module docstring).
    """

    joint_fitting: JointFittingConfig = field(default_factory=JointFittingConfig)
    static_motion: float = 0.003
    static_motion_fraction: float = 0.02
    to_world: bool = True
    max_merge_rounds: int = 10
    static_parent_window: float = 0.05
    touch_distance_m: float = 0.05
    consistency_angle_deg: float = 15.0
    consistency_offset_m: float = 0.04
    hypothesis_tolerance_m: float = 0.002

    def __post_init__(self):
        if not isinstance(self.joint_fitting, JointFittingConfig):
            raise ValueError(
                f"joint_fitting: expected a JointFittingConfig, got {type(self.joint_fitting)}"
            )
        if self.static_motion < 0 or self.static_motion_fraction < 0:
            raise ValueError(
                "static_motion, static_motion_fraction: expected non-negative values, got "
                f"{self.static_motion}, {self.static_motion_fraction}"
            )
        if int(self.max_merge_rounds) < 1:
            raise ValueError(f"max_merge_rounds: expected >= 1, got {self.max_merge_rounds}")
        for name in ("consistency_angle_deg", "consistency_offset_m"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: expected a positive number, got {v}")
        if not (np.isfinite(self.hypothesis_tolerance_m) and self.hypothesis_tolerance_m >= 0):
            raise ValueError(
                "hypothesis_tolerance_m: expected a distance >= 0 (0: off), got "
                f"{self.hypothesis_tolerance_m}"
            )
        if not (np.isfinite(self.touch_distance_m) and self.touch_distance_m >= 0):
            raise ValueError(
                f"touch_distance_m: expected a distance >= 0 (0: off), got {self.touch_distance_m}"
            )


@dataclass(frozen=True, kw_only=True)
class StructureEstimate:
    """The model and the evidence behind it.

    Fields:
        model: the ``KinematicModel``.
        pair_fits: ``(i, j) -> JointFit`` of body ``j`` relative to body ``i`` for every
            pair of the final (merged) bodies, ``i < j``.
        tree_fits: ``(parent, child) -> JointFit`` for the tree edges.
        merged: ``id -> tuple of the original body ids merged into it`` (only merges).
        motion: ``id -> largest RMS displacement`` of each final body (input units).
        scales: ``id -> scale`` applied to each body (1 unless monocular).
        dropped: ``id -> reason`` for the input bodies left out.
    """

    model: KinematicModel
    pair_fits: dict = field(default_factory=dict)
    tree_fits: dict = field(default_factory=dict)
    merged: dict = field(default_factory=dict)
    motion: dict = field(default_factory=dict)
    scales: dict = field(default_factory=dict)
    dropped: dict = field(default_factory=dict)


def _not_ok(message: str, *, scale_known: bool = True, **kw) -> StructureEstimate:
    return StructureEstimate(
        model=KinematicModel(
            bodies=(), joints=(), ok=False, message=message, scale_known=scale_known
        ),
        **kw,
    )


def _motion_of(traj: np.ndarray, config: JointFittingConfig) -> float:
    X = body_poses(traj, config=config)
    good = np.all(np.isfinite(X), axis=(1, 2))
    p0 = traj[:, 0]
    p0 = p0[np.all(np.isfinite(p0), axis=1)]
    if not np.any(good) or len(p0) == 0:
        return 0.0
    moved = np.einsum("tij,mj->tmi", X[good, :3, :3], p0) + X[good, None, :3, 3]
    return float(np.sqrt(np.mean(np.sum((moved - p0[None]) ** 2, axis=2), axis=1)).max())


def _extent(points: np.ndarray) -> float:
    c = np.median(points, axis=0)
    return 2.0 * float(np.quantile(np.linalg.norm(points - c, axis=1), 0.9))


def _first_points(traj: np.ndarray) -> np.ndarray:
    p0 = traj[:, 0]
    return p0[np.all(np.isfinite(p0), axis=1)]


def _gap(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest distance between two point sets."""
    if len(a) == 0 or len(b) == 0:
        return float("inf")
    return float(cKDTree(a).query(b, k=1)[0].min())


def _tree_weight(fit, points_i: np.ndarray, points_j: np.ndarray, config) -> float:
    """A pair's weight in the kinematic tree: its winning confidence, less up to
    ``static_parent_window`` when the bodies' points, or a revolute axis and the points,
    are apart (``touch_distance_m``: none below it, all of it at twice it)."""
    gap = _gap(points_i, points_j)
    point, axis = np.asarray(fit.point), np.asarray(fit.axis)
    if fit.type == "revolute" and np.all(np.isfinite(point)) and np.all(np.isfinite(axis)):
        # A hinge is where the bodies are: its axis passes through or beside them.
        gap = max(gap, _line_gap(np.concatenate([points_i, points_j]), point, axis))
    touch = config.touch_distance_m
    far = float(np.clip(gap / touch - 1.0, 0.0, 1.0)) if touch > 0 else 0.0
    return float(np.max(fit.confidences)) - config.static_parent_window * far


def _line_gap(points: np.ndarray, point: np.ndarray, axis: np.ndarray) -> float:
    """Smallest distance from ``points`` to the line through ``point`` along ``axis``."""
    if len(points) == 0:
        return float("inf")
    a = axis / np.linalg.norm(axis)
    rel = points - point
    return float(np.linalg.norm(rel - np.outer(rel @ a, a), axis=1).min())


def _transform_points(X: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ X[:3, :3].T + X[:3, 3]


@dataclass(frozen=True)
class JointExplanation:
    """How well one given joint explains a push's relative motion (:func:`explain_by_joint`).

    Fields:
        q: (T,) the joint coordinate fitted in every frame (radians or metres, 0 in the
            first frame; NaN where fewer than 3 points are seen in it and the first).
        rms_joint: RMS distance (m) of the child's points from where the joint carries
            them.
        rms_free: the same for the best free rigid motion per frame (the noise floor).
        motion: RMS displacement (m) of the child's points relative to the parent.
    """

    q: np.ndarray
    rms_joint: float
    rms_free: float
    motion: float


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation matrix of ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def explain_by_joint(
    parent_traj: np.ndarray,
    child_traj: np.ndarray,
    joint_type: str,
    axis: np.ndarray,
    point: np.ndarray | None = None,
    *,
    config: JointFittingConfig | None = None,
) -> JointExplanation | None:
    """Fits one coordinate of a given joint to the child's motion relative to the parent.

    The joint's axis (and, revolute, a point on it) is known, e.g. from an earlier push:
    what is left to fit per frame is one angle (revolute: the closed-form rotation about
    the axis that best maps the first frame's points, projected on the plane normal to
    it, onto the frame's) or one displacement (prismatic: the mean displacement along the
    axis). Unlike a free fit of the joint (a circle through arcs of a few millimetres is
    ill-conditioned), this stays exact for a joint that barely moved, which is why it is
    the test of an earlier joint against a push that hardly actuated it.

    Args:
        parent_traj, child_traj: (M, T, 3) the two bodies' point trajectories (NaN where
            missing), the same frame as ``axis`` and ``point``.
        joint_type: "revolute" or "prismatic".
        axis: (3,) the joint's axis direction.
        point: (3,) a point on a revolute axis.
        config: the fitting parameters (``min_points``, the registration's trimming).

    Returns:
        A :class:`JointExplanation`, or None when the parent's motion is unknown in every
        frame or fewer than ``min_points`` child points are seen in the first frame.

    Raises:
        ValueError: for another joint type, or an axis (point) that is not finite.
    """
    config = config or JointFittingConfig()
    if joint_type not in ("revolute", "prismatic"):
        raise ValueError(f"joint_type: expected revolute or prismatic, got {joint_type!r}")
    a = np.asarray(axis, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-12:
        raise ValueError(f"axis: expected a finite non-zero (3,) direction, got {axis}")
    a = a / np.linalg.norm(a)
    o = np.zeros(3)
    if joint_type == "revolute":
        o = np.asarray(point, dtype=np.float64) if point is not None else np.full(3, np.nan)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise ValueError(f"point: expected a finite (3,) point on the axis, got {point}")
    poses = body_poses(parent_traj, config=config)
    if not np.any(np.all(np.isfinite(poses), axis=(1, 2))):
        return None
    rel = relative_trajectories(child_traj, poses)
    p0 = rel[:, 0]
    seen0 = np.all(np.isfinite(p0), axis=1)
    if seen0.sum() < int(config.min_points):
        return None
    T = rel.shape[1]
    q = np.full(T, np.nan)
    q[0] = 0.0
    sq_joint = sq_free = sq_motion = 0.0
    count = 0
    for t in range(1, T):
        seen = seen0 & np.all(np.isfinite(rel[:, t]), axis=1)
        if seen.sum() < 3:
            continue
        x0, xt = p0[seen], rel[seen, t]
        if joint_type == "revolute":
            u0 = (x0 - o) - np.outer((x0 - o) @ a, a)
            ut = (xt - o) - np.outer((xt - o) @ a, a)
            q[t] = float(np.arctan2(np.sum(np.cross(u0, ut) @ a), np.sum(u0 * ut)))
            pred = (x0 - o) @ _rotation(a, q[t]).T + o
        else:
            q[t] = float(np.mean((xt - x0) @ a))
            pred = x0 + q[t] * a
        try:
            R, tr = kabsch(x0, xt)
            free = x0 @ R.T + tr
        except ValueError:
            free = pred
        sq_joint += float(((xt - pred) ** 2).sum())
        sq_free += float(((xt - free) ** 2).sum())
        sq_motion += float(((xt - x0) ** 2).sum())
        count += int(seen.sum())
    if count == 0:
        return None
    return JointExplanation(
        q=q,
        rms_joint=float(np.sqrt(sq_joint / count)),
        rms_free=float(np.sqrt(sq_free / count)),
        motion=float(np.sqrt(sq_motion / count)),
    )


def _explained_joints(previous, body_motions, trajs, pair_fits, static, config):
    """(parent, child) -> (joint in the analysis frame, tree weight) for the earlier
    joints that explain this push (see ``previous`` of :func:`analyze_kinematic_structure`).
    """
    tol = float(config.hypothesis_tolerance_m)
    if previous is None or not previous.ok or tol <= 0 or body_motions.mode != "rgbd":
        return {}
    X_WC = body_motions.X_WC
    if previous.frame == "world":
        if X_WC is None or not config.to_world:
            return {}
        X_CW = np.linalg.inv(np.asarray(X_WC, dtype=np.float64))
    elif config.to_world and X_WC is not None:
        return {}  # a camera-frame model against a world-frame analysis
    else:
        X_CW = np.eye(4)
    static_before = {b.id for b in previous.bodies if b.static}
    out = {}
    for old in previous.joints:
        p, c = old.parent, old.child
        if old.type not in ("revolute", "prismatic") or p not in static or p not in static_before:
            continue
        if c not in trajs or c in static:
            continue
        f = pair_fits.get((min(p, c), max(p, c)))
        if f is not None and f.ok and f.type == old.type:
            continue  # this push's own fit agrees: its fresh geometry is used
        axis = X_CW[:3, :3] @ np.asarray(old.axis, dtype=np.float64)
        point = None
        if old.type == "revolute":
            point = _transform_points(X_CW, np.asarray(old.point, dtype=np.float64))
        e = explain_by_joint(trajs[p], trajs[c], old.type, axis, point, config=config.joint_fitting)
        if e is None or not e.rms_joint <= e.rms_free + tol:
            continue
        q = e.q
        finite = q[np.isfinite(q)]
        own = f.type if (f is not None and f.ok) else "no fit"
        out[(p, c)] = (
            DiscoveredJoint(
                parent=p,
                child=c,
                type=old.type,
                confidences=np.asarray(old.confidences, dtype=np.float64),
                axis=axis / np.linalg.norm(axis),
                point=point if point is not None else np.full(3, np.nan),
                q_range=np.array([min(0.0, finite.min()), max(0.0, finite.max())]),
                q=q,
                evidence=(
                    f"the earlier {old.type} joint on body {p} explains this push "
                    f"({e.rms_joint * 1000:.1f} mm RMS, a free rigid motion "
                    f"{e.rms_free * 1000:.1f} mm; its own fit: {own})"
                ),
            ),
            float(np.max(old.confidences)),
        )
    return out


def analyze_kinematic_structure(
    body_motions: BodyMotions,
    *,
    config: KinematicsConfig | None = None,
    feature_ids=None,
    previous: KinematicModel | None = None,
) -> StructureEstimate:
    """The kinematic structure of one interaction's bodies, with its evidence.

    Args:
        body_motions: the shape and motion of every body.
        config: the parameters.
        feature_ids: optional (N,) ids of the tracks' features (``FeatureTracks.ids``), so
            that ``DiscoveredBody.feature_ids`` carries real ids (else -1).
        previous: optional model so far (body ids matched to these bodies, as the
            interactive loop keeps them). Its revolute and prismatic joints on a static
            body are tested against this push with their own axes
            (:func:`explain_by_joint`, ``KinematicsConfig.hypothesis_tolerance_m``, rgbd
            only): one that explains the motion competes for the tree with its earlier
            confidence, where this push's own fit of the pair found another type (the
            planar chain at benchmarks/tasks.py seed 8: the first link turned 3.5 deg,
            "disconnected" for the free fit, and the tree put the second link's joint on
            the base).

    Returns:
        A :class:`StructureEstimate`; its model has ``ok=False`` and a message when no body
        is usable or nothing moved.

    Raises:
        ValueError: if ``body_motions`` is not a ``BodyMotions``.
    """
    config = config or KinematicsConfig()
    if not isinstance(body_motions, BodyMotions):
        raise ValueError(f"body_motions: expected a BodyMotions, got {type(body_motions).__name__}")
    jcfg = config.joint_fitting
    scale_known = body_motions.mode == "rgbd"
    ids_all = None if feature_ids is None else np.asarray(feature_ids, dtype=np.int64)
    trajs: dict[int, np.ndarray] = {}
    fids: dict[int, np.ndarray] = {}
    dropped: dict[int, str] = {}
    for bm in body_motions.bodies:
        if not bm.ok:
            dropped[bm.body] = f"not ok: {bm.message}"
            continue
        traj = bm.trajectory()
        pts = bm.points[np.all(np.isfinite(bm.points), axis=1)]
        if len(pts) < jcfg.min_points:
            dropped[bm.body] = f"{len(pts)} points (at least {jcfg.min_points} needed)"
            continue
        s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
        if s[1] <= jcfg.collinear_tolerance * s[0]:
            dropped[bm.body] = "collinear points"
            continue
        trajs[bm.body] = traj
        if ids_all is not None and bm.feature_rows.size and bm.feature_rows.max() < len(ids_all):
            fids[bm.body] = ids_all[bm.feature_rows]
        else:
            fids[bm.body] = np.full(bm.points.shape[0], -1, dtype=np.int64)
    dropped_msg = "; ".join(f"body {b} left out ({r})" for b, r in sorted(dropped.items()))
    if not trajs:
        return _not_ok(
            "no usable body" + (f": {dropped_msg}" if dropped_msg else ""),
            scale_known=scale_known,
            dropped=dropped,
        )
    scales = {b: 1.0 for b in trajs}
    merged: dict[int, tuple[int, ...]] = {}
    # Monocular bodies with the identity motion in every frame: seen by a static camera,
    # their depth is not observable, so the relative scale to them is not either (any k
    # fits a joint to a body that does not move): those pairs are fitted with k = 1, the
    # child keeps its own gauge (mean depth 1, like the static body's points).
    unscaled = set()
    if not scale_known:
        for bm in body_motions.bodies:
            if bm.body in trajs and np.allclose(bm.poses, np.eye(4)[None], atol=1e-12):
                unscaled.add(bm.body)

    def fit(i: int, j: int) -> JointFit:
        known = scale_known or bool({i, j} & unscaled)
        return fit_joint(trajs[i], trajs[j], config=jcfg, scale_known=known)

    def static_threshold(b: int) -> float:
        th = config.static_motion_fraction * _extent(
            trajs[b][:, 0][np.all(np.isfinite(trajs[b][:, 0]), axis=1)]
        )
        return max(th, config.static_motion) if scale_known else th

    # Pair fits and rigid merging.
    pair_fits: dict[tuple[int, int], JointFit] = {}
    for _ in range(int(config.max_merge_rounds)):
        ids = sorted(trajs)
        pair_fits = {
            (i, j): pair_fits.get((i, j)) or fit(i, j)
            for a, i in enumerate(ids)
            for j in ids[a + 1 :]
        }
        rigid = nx.Graph()
        rigid.add_nodes_from(ids)
        rigid.add_edges_from(k for k, f in pair_fits.items() if f.ok and f.type == "rigid")
        groups = [sorted(c) for c in nx.connected_components(rigid) if len(c) > 1]
        if not groups:
            break
        for group in groups:
            keep = group[0]
            parts = [trajs[keep]]
            ids_parts = [fids[keep]]
            for other in group[1:]:
                # The relative scale of ``other`` to ``keep`` along the rigid path
                # (fit (i, j) scales j by k; walking j -> i divides).
                path = nx.shortest_path(rigid, keep, other)
                k = 1.0
                for a, b in zip(path[:-1], path[1:], strict=True):
                    fab = pair_fits[(min(a, b), max(a, b))]
                    k *= fab.relative_scale if a < b else 1.0 / fab.relative_scale
                parts.append(k * trajs.pop(other))
                ids_parts.append(fids.pop(other))
                scales.pop(other)
            trajs[keep] = np.concatenate(parts, axis=0)
            fids[keep] = np.concatenate(ids_parts)
            pieces = set(merged.get(keep, (keep,)))
            for o in group[1:]:
                pieces |= set(merged.pop(o, (o,)))
            merged[keep] = tuple(sorted(pieces))
            for key in [k for k in pair_fits if set(k) & set(group)]:
                pair_fits.pop(key)
    ids = sorted(trajs)
    pair_fits = {
        (i, j): pair_fits.get((i, j)) or fit(i, j) for a, i in enumerate(ids) for j in ids[a + 1 :]
    }
    motion = {b: _motion_of(trajs[b], jcfg) for b in ids}
    static = {b for b in ids if motion[b] < static_threshold(b)}
    num_points = {b: trajs[b].shape[0] for b in ids}
    # The root: among the static bodies the largest (all of them are equally unmoved; the
    # background is usually the largest), else the world.
    root = max(static, key=lambda b: (num_points[b], -b)) if static else -1
    nothing_moved = len(static) == len(ids)
    message_nothing = "nothing moved: every body is static" if nothing_moved else ""

    hypotheses = _explained_joints(previous, body_motions, trajs, pair_fits, static, config)
    # The kinematic tree. All static bodies are one rigid "world" group represented by the
    # root: a moving body's edge to it is its best non-disconnected relation to any static
    # body, and its joint is then fitted against the root itself.
    static_joints: list[DiscoveredJoint] = []
    graph = nx.Graph()
    graph.add_nodes_from(b for b in ids if b not in static or b == root)
    for (i, j), f in pair_fits.items():
        if not (f.ok and f.type != "disconnected") or (i in static and j in static):
            continue
        a = root if i in static else i
        b = root if j in static else j
        w = _tree_weight(f, _first_points(trajs[i]), _first_points(trajs[j]), config)
        if not graph.has_edge(a, b) or graph[a][b]["weight"] < w:
            graph.add_edge(a, b, weight=w)
    for (_, c), (_, w) in hypotheses.items():
        if not graph.has_edge(root, c) or graph[root][c]["weight"] < w:
            graph.add_edge(root, c, weight=w)
    tree = nx.maximum_spanning_tree(graph, weight="weight")
    # Which static body a moving body hangs from: among the static bodies whose relation
    # to it is (nearly, within ``static_parent_window``) the best, the one that touches it
    # (smallest nearest-neighbour distance between the point sets) - a joint joins bodies
    # in contact, e.g. a laptop screen's hinge is on the keyboard, not on the table.
    static_parent: dict[int, int] = {}
    for m in ids:
        if m in static:
            continue
        cands = []
        for s_id in static:
            f = pair_fits.get((min(s_id, m), max(s_id, m)))
            if f is not None and f.ok and f.type != "disconnected":
                cands.append((float(f.confidences.max()), s_id))
            if (s_id, m) in hypotheses:
                cands.append((hypotheses[(s_id, m)][1], s_id))
        if not cands:
            continue
        best = max(c for c, _ in cands)
        near = [s_id for c, s_id in cands if c >= best - config.static_parent_window]
        child_pts = _first_points(trajs[m])
        static_parent[m] = min(
            near, key=lambda s_id: (_gap(_first_points(trajs[s_id]), child_pts), s_id != root)
        )
    for b in sorted(static - {root}):
        joints_static = DiscoveredJoint(parent=root, child=b, type="rigid", confidences=np.zeros(4))
        static_joints.append(joints_static)
    joints: list[DiscoveredJoint] = list(static_joints)
    tree_fits: dict[tuple[int, int], JointFit] = {}
    kept_joints: list[DiscoveredJoint] = []  # earlier joints that explain this push
    parent_of: dict[int, int] = {}
    for comp in sorted(nx.connected_components(tree), key=min):
        if root in comp:
            top = root
        else:
            # A free group: its hub (most joints), then the largest, then the least moving.
            top = min(comp, key=lambda b: (-tree.degree(b), -num_points[b], motion[b], b))
        for parent, child in nx.bfs_edges(tree, top):
            if parent == root and child in static_parent:
                parent = static_parent[child]
            parent_of[child] = parent
            if (parent, child) in hypotheses:
                kept_joints.append(hypotheses[(parent, child)][0])
                continue
            f = pair_fits.get((parent, child))  # already fitted in this orientation
            if f is None:
                f = fit(parent, child)
            tree_fits[(parent, child)] = f
        if top == root:
            continue
        key = (min(root, top), max(root, top))
        f = pair_fits.get(key) if root != -1 else None
        conf = f.confidences if (f is not None and f.ok) else np.zeros(4)
        joints.append(
            DiscoveredJoint(parent=root, child=top, type="disconnected", confidences=conf)
        )
        parent_of[top] = root
    # Monocular: scale subtrees to their parents' scales (top-down order of the BFS).
    if not scale_known:
        for (parent, child), f in tree_fits.items():
            if f.ok and f.type != "disconnected":
                scales[child] = scales.get(parent, 1.0) * f.relative_scale

    X_out = np.eye(4)
    frame = "camera"
    if config.to_world and body_motions.X_WC is not None:
        X_out = np.asarray(body_motions.X_WC)
        frame = "world"
    R_out = X_out[:3, :3]
    for (parent, child), f in tree_fits.items():
        if not f.ok or f.type is None:
            joints.append(
                DiscoveredJoint(
                    parent=parent,
                    child=child,
                    type="disconnected",
                    confidences=np.zeros(4),
                )
            )
            continue
        j = f.to_discovered_joint(parent, child)
        s = scales.get(parent, 1.0)
        axis = R_out @ j.axis if np.all(np.isfinite(j.axis)) else j.axis
        point = _transform_points(X_out, s * j.point) if np.all(np.isfinite(j.point)) else j.point
        q = j.q
        q_range = j.q_range
        if j.type == "prismatic":
            q = None if q is None else s * q
            q_range = s * q_range
        joints.append(dataclasses.replace(j, axis=axis, point=point, q=q, q_range=q_range))
    for j in kept_joints:
        point = _transform_points(X_out, j.point) if np.all(np.isfinite(j.point)) else j.point
        joints.append(dataclasses.replace(j, axis=R_out @ j.axis, point=point))
    bodies = []
    for b in ids:
        p0 = trajs[b][:, 0]
        good = np.all(np.isfinite(p0), axis=1)
        bodies.append(
            DiscoveredBody(
                id=b,
                points=_transform_points(X_out, scales.get(b, 1.0) * p0[good]),
                feature_ids=fids[b][good],
                static=b in static and root != -1,
            )
        )
    parts = []
    if merged:
        parts.append(
            "merged rigidly connected pieces: "
            + ", ".join(f"{k} <- {list(v)}" for k, v in sorted(merged.items()))
        )
    if dropped_msg:
        parts.append(dropped_msg)
    for j in kept_joints:
        parts.append(f"body {j.child}: {j.evidence}")
    if message_nothing:
        parts.append(message_nothing)
    model = KinematicModel(
        bodies=tuple(bodies),
        joints=tuple(sorted(joints, key=lambda jj: (jj.child, jj.parent))),
        root=root,
        frame=frame,
        scale_known=scale_known,
        ok=not nothing_moved,
        message="; ".join(parts),
    )
    return StructureEstimate(
        model=model,
        pair_fits=pair_fits,
        tree_fits=tree_fits,
        merged=merged,
        motion=motion,
        scales=scales,
        dropped=dropped,
    )


def estimate_kinematic_structure(
    body_motions: BodyMotions,
    *,
    config: KinematicsConfig | None = None,
    feature_ids=None,
    previous: KinematicModel | None = None,
) -> KinematicModel:
    """The ``KinematicModel`` of one interaction (see :func:`analyze_kinematic_structure`).

    Args:
        body_motions: the shape and motion of every body.
        config: the parameters.
        feature_ids: optional (N,) feature ids of the tracks.
        previous: optional model so far, whose joints this push is tested against.

    Returns:
        The model (``ok=False`` with a message when there is too little evidence).

    Raises:
        ValueError: if ``body_motions`` is not a ``BodyMotions``.
    """
    return analyze_kinematic_structure(
        body_motions, config=config, feature_ids=feature_ids, previous=previous
    ).model


def _body_transform(old: DiscoveredBody, new: DiscoveredBody) -> np.ndarray | None:
    """The motion of a body between two models from shared feature ids (>= 6), or None."""
    shared, io, jn = np.intersect1d(old.feature_ids, new.feature_ids, return_indices=True)
    keep = shared >= 0
    if keep.sum() < 6:
        return None
    try:
        R, t = kabsch(old.points[io[keep]], new.points[jn[keep]])
    except ValueError:
        return None
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = t
    return X


#: The ``evidence`` of a pair made disconnected by two contradicting fits.
CONTRADICTED = "contradicting fits: "


def _contradiction(old, new, X_old_to_new, metric: bool, angle_deg: float, offset: float) -> str:
    """Why two fits of the same joint type cannot be one joint ("" when they can be).

    ``X_old_to_new`` moves the old fit into the new configuration; None (the parent's
    motion since is unknown) compares nothing: an axis that turned with its parent would
    look like a contradiction."""
    if X_old_to_new is None:
        return ""
    a_old = X_old_to_new[:3, :3] @ np.asarray(old.axis, dtype=float)
    p_old = np.asarray(old.point, dtype=float)
    if np.all(np.isfinite(p_old)):
        p_old = _transform_points(X_old_to_new, p_old)
    a_new = np.asarray(new.axis, dtype=float)
    if not (np.all(np.isfinite(a_old)) and np.all(np.isfinite(a_new))):
        return ""
    cos = abs(float(a_old @ a_new)) / max(np.linalg.norm(a_old) * np.linalg.norm(a_new), 1e-12)
    angle = float(np.degrees(np.arccos(np.clip(cos, 0.0, 1.0))))
    if angle > angle_deg:
        return f"{new.type} axes of two pushes {angle:.0f} deg apart"
    if new.type == "revolute" and metric:
        d = np.asarray(new.point, dtype=float) - p_old
        if np.all(np.isfinite(d)):
            u = a_new / np.linalg.norm(a_new)
            gap = float(np.linalg.norm(d - (d @ u) * u))
            if gap > offset:
                return f"revolute axes of two pushes {gap * 1000:.0f} mm apart"
    return ""


def merge_kinematic_models(
    previous: KinematicModel,
    new: KinematicModel,
    *,
    consistency_angle_deg: float = 15.0,
    consistency_offset_m: float = 0.04,
) -> KinematicModel:
    """Accumulates two interactions' models (the rule is in the module docstring).

    Args:
        previous: the model so far.
        new: the model of the latest interaction.
        consistency_angle_deg, consistency_offset_m: see :class:`KinematicsConfig`.

    Returns:
        The combined model, in ``new``'s configuration and frame.

    Raises:
        ValueError: if an argument is not a ``KinematicModel`` or the frames differ.
    """
    for name, m in (("previous", previous), ("new", new)):
        if not isinstance(m, KinematicModel):
            raise ValueError(f"{name}: expected a KinematicModel, got {type(m).__name__}")
    if not previous.ok:
        return new
    if not new.ok:
        return dataclasses.replace(
            previous, message=f"{previous.message}; latest: {new.message}".strip("; ")
        )
    if previous.frame != new.frame:
        raise ValueError(f"new: frame {new.frame!r} differs from the previous {previous.frame!r}")
    new_ids = {b.id for b in new.bodies}
    bodies = list(new.bodies) + [b for b in previous.bodies if b.id not in new_ids]
    body_ids = {b.id for b in bodies}
    prev_by_child = {j.child: j for j in previous.joints}
    new_parent = {j.child: j.parent for j in new.joints}
    joints = []
    notes = []
    moving = ("revolute", "prismatic")
    # A free body (it slid on its own once) stays free when a later push leaves it still.
    kept_types = (*moving, "disconnected")

    def is_static(body_id: int) -> bool:
        if body_id == -1:
            return True
        for m in (new, previous):
            if any(b.id == body_id for b in m.bodies):
                return any(b.id == body_id and b.static for b in m.bodies)
        return False

    def parent_motion(parent: int) -> np.ndarray | None:
        """The old parent's motion from the previous model's configuration to the new one."""
        if is_static(parent) and (new.frame == "world" or previous.root == new.root):
            return np.eye(4)  # a fixed parent seen by a static camera
        if parent in new_ids and any(b.id == parent for b in previous.bodies):
            try:
                return _body_transform(previous.body(parent), new.body(parent))
            except ValueError:
                return None
        return None

    def creates_cycle(parent: int, child: int) -> bool:
        seen = set()
        p = parent
        while p != -1 and p not in seen:
            if p == child:
                return True
            seen.add(p)
            p = new_parent.get(p, -1)
        return False

    for j in new.joints:
        old = prev_by_child.get(j.child)
        same = old is not None and old.parent == j.parent
        # The same joint: the same parent, or a static parent both times (the static
        # background may be split differently by another push).
        comparable = old is not None and (
            same or (is_static(old.parent) and is_static(j.parent) and j.parent in body_ids)
        )
        if j.type in moving and comparable:
            if old.type == "disconnected" and old.evidence.startswith(CONTRADICTED):
                # Already contradicted: one more push that looks like a single joint.
                joints.append(dataclasses.replace(old, parent=j.parent))
                new_parent[j.child] = j.parent
                continue
            if old.type == j.type:
                why = _contradiction(
                    old,
                    j,
                    parent_motion(old.parent),
                    new.scale_known and new.frame == "world",
                    consistency_angle_deg,
                    consistency_offset_m,
                )
                if why:
                    joints.append(
                        DiscoveredJoint(
                            parent=j.parent,
                            child=j.child,
                            type="disconnected",
                            confidences=np.array([0.0, 0.0, 0.0, 1.0]),
                            evidence=CONTRADICTED + why,
                        )
                    )
                    notes.append(f"body {j.child} is free: {why}")
                    continue
        if j.type in moving:
            if same and old.type == j.type:
                shift = 0.0
                if old.q is not None and np.any(np.isfinite(old.q)):
                    shift = float(old.q[np.isfinite(old.q)][-1])
                lo = min(j.q_range[0], old.q_range[0] - shift)
                hi = max(j.q_range[1], old.q_range[1] - shift)
                j = dataclasses.replace(j, q_range=np.array([lo, hi]))
            joints.append(j)
            continue
        if same and j.type == "disconnected" and j.confidences[3] > 0:
            # Relative motion that no joint explains, between the same two bodies: evidence
            # against the earlier joint (one straight slide of a free laptop looked
            # prismatic; thesis section 10.4: more pushes show it is disconnected).
            joints.append(j)
            continue
        # No relative motion now ("rigid", or "disconnected" without evidence or from
        # another parent:
        # the tree of a push that did not actuate the joint can hang the child elsewhere).
        # That is no evidence against the earlier degree of freedom: keep it, with its
        # parent, moved into the new configuration where the parent's motion is known.
        if (
            old is not None
            and old.type in kept_types
            and (old.parent == -1 or old.parent in body_ids)
            and not creates_cycle(old.parent, j.child)
        ):
            X = parent_motion(old.parent)
            shift = 0.0
            if old.q is not None and np.any(np.isfinite(old.q)):
                shift = float(old.q[np.isfinite(old.q)][-1])
            kept = dataclasses.replace(old, q_range=old.q_range - shift, q=None)
            if X is not None:
                point = old.point
                if np.all(np.isfinite(point)):
                    point = _transform_points(X, point)
                kept = dataclasses.replace(kept, axis=X[:3, :3] @ old.axis, point=point)
                notes.append(f"kept the earlier {old.type} joint of body {j.child}")
            else:
                notes.append(
                    f"kept the earlier {old.type} joint of body {j.child} (its geometry is "
                    f"from the earlier configuration: the motion of body {old.parent} since "
                    "is unknown)"
                )
            new_parent[j.child] = old.parent
            joints.append(kept)
            continue
        joints.append(j)
    have = {j.child for j in joints}
    old_root_joint = prev_by_child.get(new.root)
    if (
        new.root != -1
        and new.root not in have
        and old_root_joint is not None
        and old_root_joint.type == "disconnected"
    ):
        # The body this push saw as the still background slid freely before (a cabinet
        # on the table): it is a free body in the world, not the world.
        joints.append(dataclasses.replace(old_root_joint, parent=-1))
        have.add(new.root)
        new_parent[new.root] = -1
        notes.append(f"kept the earlier freedom of body {new.root} (free in the world)")
    for j in previous.joints:
        if (
            j.child not in have
            and j.child not in new_ids
            and (j.parent == -1 or j.parent in body_ids)
            and not creates_cycle(j.parent, j.child)
        ):
            new_parent[j.child] = j.parent
            joints.append(j)
    # A body whose kept joint can move (or that is free) is not static, even if it did not
    # move this time.
    movable = {j.child for j in joints if j.type in kept_types}
    bodies = [dataclasses.replace(b, static=False) if b.id in movable else b for b in bodies]
    message = "; ".join([m for m in (new.message, *notes) if m])
    return KinematicModel(
        bodies=tuple(bodies),
        joints=tuple(sorted(joints, key=lambda jj: (jj.child, jj.parent))),
        root=new.root,
        frame=new.frame,
        scale_known=new.scale_known,
        ok=True,
        message=message,
    )


def update_kinematic_model(
    previous: KinematicModel | None,
    new_motions: BodyMotions,
    *,
    config: KinematicsConfig | None = None,
    feature_ids=None,
) -> KinematicModel:
    """Estimates the new interaction's structure and accumulates it onto ``previous``.

    Args:
        previous: the model so far (None or not ok: the new estimate is returned).
        new_motions: the latest interaction's body motions.
        config: the parameters.
        feature_ids: optional (N,) feature ids of the latest tracks.

    Returns:
        The accumulated ``KinematicModel`` (see :func:`merge_kinematic_models`).

    Raises:
        ValueError: on arguments of the wrong type.
    """
    config = config or KinematicsConfig()
    new = estimate_kinematic_structure(
        new_motions, config=config, feature_ids=feature_ids, previous=previous
    )
    if previous is None:
        return new
    return merge_kinematic_models(
        previous,
        new,
        consistency_angle_deg=config.consistency_angle_deg,
        consistency_offset_m=config.consistency_offset_m,
    )
