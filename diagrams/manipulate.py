"""ipm manipulate: put a discovered object into a target joint configuration, closed loop.

The model is the *discovered* one: either found first by exploring the object
(:mod:`diagrams.explore`'s loop, :class:`diagrams.interactive_perception.InteractivePerception`)
or loaded from a ``model.sdf`` that ``ipm explore`` wrote (``--model``). Ground truth is
never read to plan, act or perceive; it only fills the report's "true" fields.

The closed loop, one push at a time, in the real (simulated) station:

1. **Plan** the push with the discovered model (:func:`planning.target_mpc.plan_push`, the
   cvxpy MPC; or the reactive baseline, ``--planner reactive``).
2. **Execute** it with the PushController in the station
   (:meth:`InteractivePerception.run_interaction`, which also tracks LK features in the
   rendered RGB-D images during the push and runs the perception chain on them).
3. **Re-perceive** the configuration (:func:`observe_change`), over the approach's tracks
   and then the push's (the tracker restarts at the push phase; an approach can brush the
   object): every feature tracked from the first to the last frame of a window is given to
   the model link whose oriented box (at the configuration estimated before, grown to at
   least 2 cm half-thickness; the smallest box where several hold it) contains its first
   3-D position (from depth, in the world); a floating link's new pose is the RANSAC Kabsch
   fit of its features' motion; then, parents before children, each joint's new value is
   the one whose model motion of the child (the model's forward kinematics, the parent at
   its new estimate) maps most of the child's features from their first to their last
   positions within ``inlier_m`` (a grid search and a bounded Brent refinement of the
   truncated squared error, then least squares over the features that fit). The features
   that moved are tried first (for a one-joint model, also those no link's box claims: the
   box of a leaf is off by its axis's error); features of the table or of another link
   that fall in a link's box do not pull the estimate. This is registration of the
   discovered model to the tracked features: it measures each push's joint change from the
   camera only.
4. **Update** the estimate and the MPC's push efficiency, **re-plan**; stop when every target
   joint is within tolerance ("reached"), the budget is spent ("budget spent") or the
   planner finds the target unreachable ("infeasible", with why).

Joint coordinates are those of the discovered model: 0 is the configuration its geometry
was captured in (the first frame of the interaction that last revised it), and the target
must lie in the observed range (the model's joint limits less the object model's margin).
After exploring, the starting estimate is the model's last perceived joint values; with
``--model`` the object is assumed to be in the model's configuration (joints 0) at the start.

``report.json`` (schema ``ipm.manipulate``, version 1): the target, the final estimated and
TRUE configuration (the truth in the model's coordinates, aligned at the start of the
manipulation: ``q0 + s (q_true - q_true_start)`` with ``s`` the sign between the discovered
and the true axis; and the raw true joint values), the true and estimated errors, each push
(planned and observed joint change, the controller's phase, the features used), the stop
reason and the wall time. Overlays ``push_NN_before.png``/``_after.png`` (features coloured
by the model link they were given to) and ``replay.html`` (with ``--meshcat``). Everything is
written to a staging folder and moved into ``--out`` at the end: a failed run leaves nothing.

Bad input (an unknown object, a missing or unparseable model file, a target for a joint the
model lacks, a value outside the observed range, unparseable units, bad numbers) is one
line and exit 2, and with ``--model`` it is found before any simulation.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy.optimize import minimize_scalar

__all__ = [
    "PushLog",
    "ReperceptionConfig",
    "add_arguments",
    "initial_estimate",
    "label_features",
    "link_truth_from_pushes",
    "load_target_model",
    "observe_change",
    "run",
    "run_closed_loop",
    "true_joint_alignment",
]

SCHEMA = "ipm.manipulate"
VERSION = 1


# --------------------------------------------------------------------------- re-perception


@dataclass(frozen=True, kw_only=True)
class ReperceptionConfig:
    """Parameters of the model-based re-perception of the joint configuration.

    Fields:
        box_inflate_m: a feature belongs to a link when its first 3-D position is inside the
            link's oriented box grown by this much, m.
        box_min_half_m: the half widths of a link's box are first raised to at least this,
            m (see :func:`label_features`).
        min_features: a link needs at least this many features to be observed.
        moved_m: a feature moved in the push when its first and last positions are this
            far apart, m; a joint's change is first sought in the features that moved (see
            :func:`observe_change`).
        inlier_m: a feature fits a motion when the motion maps its first position within
            this distance of its last one, m. The fits maximize the fitting features (a
            truncated squared error: features of the table or of another link that fall in
            a link's box, and bad tracks, do not pull the estimate), then refine by least
            squares over the features that fit.
        ransac_iterations: 3-point samples tried for the rigid motion of a floating link.
        seed: seed of those samples (the result is deterministic).
        window_rad, window_m: the joint change searched, either side of the estimate before
            the push (revolute rad, prismatic m).
        grid: the number of grid samples over the window before the Brent refinement.
        held_fraction, held_mass_ratio: after a push on a link, its floating parent, if at
            least ``held_mass_ratio`` times heavier (model masses) than the link and what
            hangs from it, keeps its pose when at least ``held_fraction`` of its features
            that the link's motion does not explain did not move (within ``inlier_m``).
        touch_look_ahead_m, touch_margin_m: before each push the contact point moves back
            along the push to the first surface the depth points show in the fingertip's
            path (its radius plus ``touch_margin_m``) up to ``touch_look_ahead_m`` before
            it (:func:`planning.target_mpc.first_touch`); 0 leaves it on the model's box.
        model_clearance_m: the controller's clearance cloud also gets points this far
            apart on the model's link boxes at the current estimate
            (:meth:`planning.target_mpc.TargetModel.surface_points_W`): the camera does not
            see what the parked arm hides (after a retract in front of a door, the leaf's
            top edge, which the next approach must rise over); 0: depth points only.
    """

    box_inflate_m: float = 0.005
    box_min_half_m: float = 0.02
    moved_m: float = 0.008
    min_features: int = 6
    inlier_m: float = 0.004
    ransac_iterations: int = 200
    seed: int = 0
    window_rad: float = math.radians(60.0)
    window_m: float = 0.15
    grid: int = 121
    held_fraction: float = 0.5
    held_mass_ratio: float = 2.0
    touch_look_ahead_m: float = 0.06
    touch_margin_m: float = 0.003
    model_clearance_m: float = 0.01

    def __post_init__(self):
        for name in ("inlier_m", "window_rad", "window_m", "moved_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: expected a finite positive value, got {v}")
        for name in (
            "box_inflate_m",
            "box_min_half_m",
            "touch_look_ahead_m",
            "touch_margin_m",
            "model_clearance_m",
        ):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name}: expected a finite value >= 0 in m, got {v}")
        if not (math.isfinite(self.held_mass_ratio) and self.held_mass_ratio > 0):
            raise ValueError(
                f"held_mass_ratio: expected a positive ratio, got {self.held_mass_ratio}"
            )
        if not 0 < self.held_fraction <= 1:
            raise ValueError(f"held_fraction: expected a share in (0, 1], got {self.held_fraction}")
        if int(self.min_features) < 3:
            raise ValueError(f"min_features: expected an integer >= 3, got {self.min_features}")
        if int(self.ransac_iterations) < 1:
            raise ValueError(
                f"ransac_iterations: expected an integer >= 1, got {self.ransac_iterations}"
            )
        if int(self.grid) < 3:
            raise ValueError(f"grid: expected an integer >= 3, got {self.grid}")


def label_features(model, q, p_W: np.ndarray, *, inflate: float = 0.005, min_half: float = 0.02):
    """Gives each 3-D point the model link whose oriented box holds it.

    Args:
        model: the :class:`~planning.target_mpc.TargetModel`.
        q: the configuration the boxes are placed at (see ``TargetModel.check_configuration``).
        p_W: (N, 3) points in the world, m (NaN rows get no link).
        inflate: the boxes are grown by this much, m.
        min_half: before that, every half width is raised to at least this, m: a thin
            plate's box (a door leaf, seen on one face) is as thin as its points, and a
            centimetre of error in the estimated axis puts the leaf's features beside it.

    Returns:
        ``(labels, names)``: (N,) int index into ``names`` (-1: in no box), and the link
        names. A point inside several boxes goes to the link of the smallest of them: a
        door leaf's or a drawer's features also lie inside the bounding box of the frame
        around them. Points of another link that fall in a small box are outliers for the
        robust fits that use the labels.

    Raises:
        ValueError: a bad configuration or points not of shape (N, 3).
    """
    p_W = np.asarray(p_W, dtype=float)
    if p_W.ndim != 2 or p_W.shape[1] != 3:
        raise ValueError(f"p_W: expected (N, 3) points, got shape {p_W.shape}")
    model.set_configuration(q)
    names = list(model.bodies_with_candidates)
    volume = np.full((len(p_W), len(names)), np.inf)  # of the smallest box holding a point
    finite = np.isfinite(p_W).all(axis=1)
    for k, name in enumerate(names):
        for R, p, half in model.body_boxes_W(name):
            grown = np.maximum(np.asarray(half, dtype=float), min_half) + inflate
            local = (p_W[finite] - p) @ R
            inside = np.all(np.abs(local) <= grown, axis=1)
            v = float(np.prod(2.0 * grown))
            rows = np.flatnonzero(finite)[inside]
            volume[rows, k] = np.minimum(volume[rows, k], v)
    labels = np.full(len(p_W), -1, dtype=np.int64)
    if names:
        best = np.argmin(volume, axis=1)
        held = np.isfinite(volume[np.arange(len(p_W)), best])
        labels[held] = best[held]
    return labels, names


def _robust_rigid(P: np.ndarray, Q: np.ndarray, config: ReperceptionConfig):
    """RANSAC (3-point Kabsch) fit of ``Q ~ R P + t``, refitted on the features that fit.

    Returns:
        (4x4 transform, rms error of the fitting features in m, number of them).

    Raises:
        ValueError: no sample of 3 non-collinear points.
    """
    from perception.registration import kabsch

    def fit(mask):
        R, t = kabsch(P[mask], Q[mask])
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = R, t
        return X, np.linalg.norm(P @ R.T + t - Q, axis=1)

    rng = np.random.default_rng(config.seed)
    best, best_count = None, -1
    for _ in range(int(config.ransac_iterations)):
        sample = np.zeros(len(P), dtype=bool)
        sample[rng.choice(len(P), 3, replace=False)] = True
        try:
            _, err = fit(sample)
        except ValueError:
            continue
        count = int(np.count_nonzero(err <= config.inlier_m))
        if count > best_count:
            best, best_count = err <= config.inlier_m, count
    if best is None:
        raise ValueError("points: no 3 non-collinear points to fit a rigid motion")
    mask = best if np.count_nonzero(best) >= 3 else np.ones(len(P), dtype=bool)
    for _ in range(3):
        try:
            X, err = fit(mask)
        except ValueError:
            break
        keep = err <= config.inlier_m
        if np.count_nonzero(keep) < 3 or np.array_equal(keep, mask):
            break
        mask = keep
    X, err = fit(mask)
    return X, float(np.sqrt(np.mean(err[mask] ** 2))), int(np.count_nonzero(mask))


def _topological_joints(model) -> list[str]:
    joints = model.joints
    by_child = {j.child: name for name, j in joints.items()}

    def depth(name, seen=()):
        parent = joints[name].parent
        if parent in by_child and by_child[parent] not in seen:
            return 1 + depth(by_child[parent], (*seen, name))
        return 0

    return sorted(joints, key=depth)


def observe_change(
    model, q, tracks, config: ReperceptionConfig | None = None, *, pushed: str | None = None
):
    """Re-perceives the configuration after a push from the features tracked during it.

    See the module docstring (step 3) for the method. When the push acted on a floating
    body that is a joint's parent (``pushed``: a light free drawer pushed into its heavy
    cabinet), that joint is fitted the other way round: the child held still in the world
    and the parent's features carried by the joint's motion (the parent's few features,
    half hidden by the fingertip, gave a poor free-body fit that said the drawer had not
    moved).

    Args:
        model: the discovered :class:`~planning.target_mpc.TargetModel`.
        q: the configuration estimate before the push (joint name -> rad or m; floating
            body name -> (4, 4) ``X_WB``; missing joints count as 0).
        tracks: the push's ``FeatureTracks`` with ``xyz`` (camera frame, from depth) and
            ``X_WC``.
        config: the re-perception parameters.
        pushed: the name of the body the push acted on, if known.

    Returns:
        ``(q_after, details, labels)``: the new estimate (joints and floating bodies not
        observed keep their value); per joint or floating body a dict ``{observed, features,
        inliers, rms_m}`` (and ``moved_features`` when the features that moved decided);
        (N,) the link index (into ``model.bodies_with_candidates``) each
        track was given, -1 for none.

    Raises:
        ValueError: tracks without depth or camera pose, or a bad configuration.
    """
    config = config or ReperceptionConfig()
    if tracks.xyz is None or tracks.X_WC is None:
        raise ValueError("tracks: expected 3-D positions (xyz, from depth) and X_WC")
    q_before = dict(model.check_configuration(q))
    for name in model.joints:
        q_before.setdefault(name, 0.0)
    model.set_configuration(q_before)
    for name in model.floating_bodies:
        if name not in q_before:
            q_before[name] = model.body_pose_W(name).GetAsMatrix4()
    labels_all = np.full(tracks.num_features, -1, dtype=np.int64)
    details: dict[str, dict] = {}
    q_after = dict(q_before)
    if tracks.num_frames < 2 or tracks.num_features == 0:
        for name in [*model.floating_bodies, *model.joints]:
            details[name] = {"observed": False, "features": 0, "inliers": 0, "rms_m": None}
        return q_after, details, labels_all
    X_WC = np.asarray(tracks.X_WC, dtype=float)
    xyz0, xyz1 = tracks.xyz[:, 0], tracks.xyz[:, -1]
    both = (
        tracks.valid[:, 0]
        & tracks.valid[:, -1]
        & np.isfinite(xyz0).all(axis=1)
        & np.isfinite(xyz1).all(axis=1)
    )
    rows = np.flatnonzero(both)
    p0 = xyz0[rows] @ X_WC[:3, :3].T + X_WC[:3, 3]
    p1 = xyz1[rows] @ X_WC[:3, :3].T + X_WC[:3, 3]
    labels, names = label_features(
        model, q_before, p0, inflate=config.box_inflate_m, min_half=config.box_min_half_m
    )
    labels_all[rows] = labels
    index = {n: k for k, n in enumerate(names)}

    def features_of(body):
        k = index.get(body)
        return np.flatnonzero(labels == k) if k is not None else np.zeros(0, dtype=np.int64)

    # A heavy free parent (a cabinet) stays put when its light child (a drawer) is pushed;
    # two free links of like mass (scissor blades) both move.
    pushed_parents = {
        info.parent
        for info in model.joints.values()
        if info.child == pushed
        and info.parent in model.floating_bodies
        and model.body_mass(info.parent) >= config.held_mass_ratio * model.subtree_mass(pushed)
    }
    for body in model.floating_bodies:
        sel = features_of(body)
        if len(sel) < config.min_features:
            details[body] = {"observed": False, "features": int(len(sel)), "inliers": 0}
            details[body]["rms_m"] = None
            continue
        if body in pushed_parents:
            # The push acted on this body's child: held still for now, checked once the
            # child's motion is known (below).
            continue
        try:
            T, rms, n = _robust_rigid(p0[sel], p1[sel], config)
        except ValueError:
            details[body] = {"observed": False, "features": int(len(sel)), "inliers": 0}
            details[body]["rms_m"] = None
            continue
        q_after[body] = T @ np.asarray(q_before[body], dtype=float)
        details[body] = {"observed": True, "features": int(len(sel)), "inliers": n, "rms_m": rms}
    # Features that moved in the push and that no joint's child or floating body claims
    # by its box: a leaf whose box is off by the estimated axis's error leaves its features
    # in the frame's (larger) box or in none.
    children = {model.joints[n].child for n in model.joints}
    claimed = np.zeros(len(rows), dtype=bool)
    for body in children | set(model.floating_bodies):
        claimed[features_of(body)] = True
    for name in _topological_joints(model):
        info = model.joints[name]
        sel = features_of(info.child)
        record = {"observed": False, "features": int(len(sel)), "inliers": 0, "rms_m": None}
        details[name] = record
        if pushed is not None and pushed == info.parent and pushed in model.floating_bodies:
            own = features_of(info.parent)
            fit = None
            if len(own) >= config.min_features:
                fit = _fit_parent_change(model, name, q_before, p0[own], p1[own], config)
            if fit is not None and fit[2] >= config.min_features:
                value, rms, n, X_WP = fit
                q_after[name] = value
                q_after[info.parent] = X_WP
                record.update(
                    observed=True, inliers=int(n), rms_m=rms, features=int(len(own)), side="parent"
                )
                details[info.parent] = {
                    "observed": True,
                    "features": int(len(own)),
                    "inliers": int(n),
                    "rms_m": rms,
                    "by_joint": name,
                }
                continue
        # "Moved" is relative to the parent: a feature that went where the parent's new
        # estimate carries it did not move the joint (a free drawer pushed into its still
        # cabinet: the drawer's top, inside the cabinet's box, moved with the drawer, and
        # the cabinet's still features are what moved relative to it).
        moved = _moved_from_parent(model, info.parent, q_before, q_after, p0, p1, config)
        # Only for a model with one joint: with several, an unclaimed feature could be any
        # child's and would pull the first joint searched.
        if len(model.joints) == 1:
            spare = np.flatnonzero(moved & ~claimed)
        else:
            spare = np.zeros(0, int)
        # First the features that moved (the child's own in its box, and the unclaimed
        # ones): when enough of them fit one joint change, the joint moved and the still
        # features in the child's box are the background's.
        fit = None
        cand = np.union1d(sel[moved[sel]], spare)
        if len(cand) >= config.min_features:
            fit = _fit_joint_change(model, name, q_before, q_after, p0[cand], p1[cand], config)
            if fit is not None and fit[2] < config.min_features:
                fit = None
            elif fit is not None:
                record.update(moved_features=int(len(cand)))
        if fit is None and len(sel) >= config.min_features:
            fit = _fit_joint_change(model, name, q_before, q_after, p0[sel], p1[sel], config)
            if fit is not None and fit[2] < config.min_features:
                # No joint change explains enough of them: the joint is not observed (a
                # change fitted to one feature out of 33 read -22 degrees for -0.3).
                record.update(inliers=int(fit[2]))
                fit = None
        if fit is None:
            continue
        value, rms, n = fit
        q_after[name] = value
        record.update(observed=True, inliers=int(n), rms_m=rms)
    for body in pushed_parents & set(model.floating_bodies):
        sel = (features_of(body), features_of(pushed))
        _check_held_parent(model, body, pushed, q_before, q_after, p0, p1, sel, details, config)
    model.set_configuration(q_before)
    return q_after, details, labels_all


def _check_held_parent(model, body, pushed, q_before, q_after, p0, p1, features, details, config):
    """A pushed child's floating parent, held still so far: its features that the child's
    new pose explains are the child's (the drawer's top, outside the drawer's box but
    inside the free cabinet's: seen only once the drawer came out); if most of the others
    did not move it stays where it was, else its pose is fitted to them and the child's
    joint refitted. ``features``: the rows of the parent's and the child's features. Updates
    ``q_after`` and ``details`` in place."""
    sel, child = features
    record = {"observed": False, "features": int(len(sel)), "inliers": 0, "rms_m": None}
    details[body] = record
    if len(sel) < config.min_features:
        return
    model.set_configuration(q_before)
    X0 = model.body_pose_W(pushed).GetAsMatrix4()
    model.set_configuration(q_after)
    X1 = model.body_pose_W(pushed).GetAsMatrix4()
    T = X1 @ np.linalg.inv(X0)
    carried = p0[sel] @ T[:3, :3].T + T[:3, 3]
    rest = sel[np.linalg.norm(carried - p1[sel], axis=1) > config.inlier_m]
    still = np.linalg.norm(p1[rest] - p0[rest], axis=1) <= config.inlier_m
    if len(rest) < config.min_features or np.count_nonzero(still) >= config.held_fraction * len(
        rest
    ):
        record.update(observed=True, inliers=int(np.count_nonzero(still)), held=True)
        return
    try:
        T_body, rms, n = _robust_rigid(p0[rest], p1[rest], config)
    except ValueError:
        return
    q_after[body] = T_body @ np.asarray(q_before[body], dtype=float)
    record.update(observed=True, features=int(len(rest)), inliers=n, rms_m=rms)
    for name, info in model.joints.items():
        if info.parent == body and info.child == pushed:
            mine = np.union1d(child, np.setdiff1d(sel, rest))  # with those in the parent's box
            fit = _fit_joint_change(model, name, q_before, q_after, p0[mine], p1[mine], config)
            if fit is not None and fit[2] >= config.min_features:
                q_after[name] = fit[0]


def _moved_from_parent(model, parent, q_before, q_after, p0, p1, config) -> np.ndarray:
    """(N,) True where a feature's last position is more than ``moved_m`` from where the
    parent's motion (its pose at ``q_after`` against ``q_before``, the world for a
    parent that is not a model body) carries its first position."""
    try:
        model.set_configuration(q_before)
        X0 = model.body_pose_W(parent).GetAsMatrix4()
        model.set_configuration(q_after)
        X1 = model.body_pose_W(parent).GetAsMatrix4()
    except (RuntimeError, ValueError):  # the world: no motion
        X0 = X1 = np.eye(4)
    finally:
        model.set_configuration(q_before)
    T = X1 @ np.linalg.inv(X0)
    carried = p0 @ T[:3, :3].T + T[:3, 3]
    return np.linalg.norm(p1 - carried, axis=1) > config.moved_m


def _fit_parent_change(model, name, q_before, p0, p1, config):
    """The joint value after a push on the joint's floating parent, the child held still.

    The parent's pose at a trial value ``v`` is the child's pose before the push times the
    inverse of the child's pose in the parent at ``v``; the parent's features are carried
    there from their first positions. Search as in :func:`_fit_joint_change`.

    Returns:
        ``(value, rms_m, inliers, X_WP)`` (the parent's new 4x4 pose), or None with fewer
        than 3 features.
    """
    if len(p0) < 3:
        return None
    info = model.joints[name]
    model.set_configuration(q_before)
    X_WC0 = model.body_pose_W(info.child).GetAsMatrix4()
    X_WP0 = model.body_pose_W(info.parent).GetAsMatrix4()
    P = p0 @ np.linalg.inv(X_WP0)[:3, :3].T + np.linalg.inv(X_WP0)[:3, 3]  # parent frame

    def parent_pose(value):
        model.set_configuration({**q_before, name: value})
        X_WP = model.body_pose_W(info.parent).GetAsMatrix4()
        X_PC = np.linalg.inv(X_WP) @ model.body_pose_W(info.child).GetAsMatrix4()
        return X_WC0 @ np.linalg.inv(X_PC)

    def errors(value):
        X = parent_pose(value)
        return np.linalg.norm(P @ X[:3, :3].T + X[:3, 3] - p1, axis=1)

    result = _best_value(errors, float(q_before[name]), info.type, config)
    model.set_configuration(q_before)
    value = result[0]
    X_WP = parent_pose(value)
    model.set_configuration(q_before)
    return (*result, X_WP)


def _fit_joint_change(model, name, q_before, q_after, p0, p1, config):
    """The joint value after the push that carries most features from ``p0`` to ``p1``.

    The child's points are taken in its frame before the push (``q_before``), moved by the
    model's forward kinematics with the parents at their new estimates (``q_after``) and the
    joint at a trial value: a grid over the search window, a bounded Brent refinement of
    the truncated squared error, then least squares over the features that fit.

    Returns:
        ``(value, rms_m, inliers)``, or None with fewer than 3 features.
    """
    if len(p0) < 3:
        return None
    info = model.joints[name]
    model.set_configuration(q_before)
    X_old_inv = model.body_pose_W(info.child).inverse().GetAsMatrix4()
    P = p0 @ X_old_inv[:3, :3].T + X_old_inv[:3, 3]  # in the child's old frame
    Q = p1
    base = dict(q_after)

    def errors(value):
        model.set_configuration({**base, name: value})
        X = model.body_pose_W(info.child).GetAsMatrix4()
        return np.linalg.norm(P @ X[:3, :3].T + X[:3, 3] - Q, axis=1)

    return _best_value(errors, float(q_before[name]), info.type, config)


def _best_value(errors, q0: float, joint_type: str, config):
    """The joint value within the search window around ``q0`` that brings most features
    within ``inlier_m`` (``errors(value)`` gives each feature's distance): a grid, a bounded
    Brent refinement of the truncated squared error, then least squares over the inliers.

    Returns:
        ``(value, rms_m, inliers)``.
    """
    window = config.window_rad if joint_type == "revolute" else config.window_m
    c2 = config.inlier_m**2
    grid = np.linspace(q0 - window, q0 + window, int(config.grid))
    step = grid[1] - grid[0]

    def truncated(v):
        return float(np.sum(np.minimum(errors(v) ** 2, c2)))

    costs = [truncated(v) for v in grid]
    k = int(np.argmin(costs))
    res = minimize_scalar(
        truncated,
        bounds=(grid[k] - step, grid[k] + step),
        method="bounded",
        options={"xatol": 1e-7},
    )
    value = float(res.x) if res.fun <= costs[k] else float(grid[k])
    mask = errors(value) <= config.inlier_m
    for _ in range(3):
        if np.count_nonzero(mask) < 3:
            break

        def squared(v, mask=mask):
            return float(np.mean(errors(v)[mask] ** 2))

        res = minimize_scalar(
            squared,
            bounds=(value - step, value + step),
            method="bounded",
            options={"xatol": 1e-7},
        )
        value = float(res.x)
        keep = errors(value) <= config.inlier_m
        if np.array_equal(keep, mask):
            break
        mask = keep
    err = errors(value)[mask] if np.any(mask) else errors(value)
    return value, float(np.sqrt(np.mean(err**2))), int(np.count_nonzero(mask))


# --------------------------------------------------------------------------- models


def load_target_model(path, *, X_WM=None):
    """Loads a discovered ``model.sdf`` (as ``ipm explore`` writes it) for planning.

    The observed ranges are the SDF joint limits less the object model's margins
    (:class:`perception.object_model.ObjectModelConfig`) for joints named as the
    object-model writer names them (``joint_<parent>_<child>``); other joints use their
    limits as they are. A link welded to the world as the writer welds the static
    background (``joint_-1_<id>``) is left out of the fingertip-clearance check (its box
    holds every static feature, the table top included).

    Args:
        path: the ``.sdf`` (or ``.urdf``) file.
        X_WM: (4, 4) pose of the model frame in the world; identity by default (explore
            writes its models in the world frame).

    Returns:
        The :class:`~planning.target_mpc.TargetModel`.

    Raises:
        ValueError: a missing file, one that does not parse, or a model without a revolute
            or prismatic joint (the message starts with ``--model``).
    """
    import re

    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from perception.object_model import ObjectModelConfig
    from planning.target_mpc import TargetModel

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--model: {path} does not exist or is not a file")
    if path.suffix.lower() not in (".sdf", ".urdf"):
        raise ValueError(f"--model: expected a .sdf or .urdf file, got {path}")
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    try:
        Parser(plant).AddModels(str(path))
        plant.Finalize()
    except Exception as e:  # noqa: BLE001 - the parser raises RuntimeError with details
        text = " ".join(str(e).split())
        raise ValueError(f"--model: cannot parse {path}: {text[:300]}") from e
    margins = ObjectModelConfig()
    ranges = {}
    static = []  # the discovered static background (welded as joint_-1_<id>)
    for index in plant.GetJointIndices():
        joint = plant.get_joint(index)
        if joint.type_name() == "weld" and re.fullmatch(r"joint_-1_\d+", joint.name()):
            static.append(joint.child_body().name())
    for index in plant.GetJointIndices():
        joint = plant.get_joint(index)
        kind = joint.type_name()
        if kind not in ("revolute", "prismatic"):
            continue
        lo = float(joint.position_lower_limits()[0])
        hi = float(joint.position_upper_limits()[0])
        if re.fullmatch(r"joint_-?\d+_\d+", joint.name()):
            m = margins.revolute_margin if kind == "revolute" else margins.prismatic_margin
            if math.isfinite(lo) and math.isfinite(hi) and hi - lo >= 2 * m:
                lo, hi = lo + m, hi - m
        ranges[joint.name()] = (lo, hi)
    try:
        model = TargetModel(
            plant,
            scene_graph=scene_graph,
            joint_ranges=ranges,
            X_WP=X_WM,
            clearance_exclude=static,
        )
    except ValueError as e:
        raise ValueError(f"--model: {path}: {e}") from e
    model._owner = builder.Build()  # keeps the plant's owner alive
    return model


def initial_estimate(kinematic_model, target_model, last_tracks=None, config=None) -> dict:
    """The configuration estimate after exploring, in the discovered model's coordinates.

    A joint's value is the last finite value of its perceived coordinate ``q`` (relative
    to the first frame of the interaction that last revised it, which is where the model's
    geometry is), else 0; a floating link's pose is its perceived motion over the last
    interaction (:func:`observe_change` from the model's configuration), else the model's.

    Args:
        kinematic_model: the accumulated ``KinematicModel``.
        target_model: its :class:`~planning.target_mpc.TargetModel`.
        last_tracks: the last interaction's tracks (None: floating links at the model pose).
        config: the re-perception parameters.

    Returns:
        Joint name -> rad or m, floating body name -> (4, 4) ``X_WB``.
    """
    from perception.object_model import joint_name

    q = {name: 0.0 for name in target_model.joints}
    target_model.set_configuration(q)
    for body in target_model.floating_bodies:
        q[body] = target_model.body_pose_W(body).GetAsMatrix4()
    if last_tracks is not None and target_model.floating_bodies:
        moved, _, _ = observe_change(target_model, q, last_tracks, config)
        for body in target_model.floating_bodies:
            q[body] = moved[body]
    for j in kinematic_model.joints:
        name = joint_name(j.parent, j.child)
        if name in q and j.q is not None and np.any(np.isfinite(j.q)):
            q[name] = float(j.q[np.isfinite(j.q)][-1])
    return q


# --------------------------------------------------------------------------- closed loop


@dataclass
class PushLog:
    """One push of the closed loop, as executed and re-perceived.

    Attributes:
        record: the interaction record (tracks, images, controller phase).
        q_before, q_after: the estimates before and after.
        details: :func:`observe_change`'s per-joint details.
        labels: (N,) link index per track (-1 none).
        wall_s: wall time of the push and its re-perception, s.
        truth: evaluation only: true joint name -> value after the push (None when not
            simulated with ground truth at hand).
    """

    record: object
    q_before: dict
    q_after: dict
    details: dict
    labels: np.ndarray
    wall_s: float
    truth: dict | None = None


@dataclass
class _Loop:
    ip: object
    model: object
    q: dict
    config: ReperceptionConfig
    truth_fn: object = None
    on_push: object = None
    pushes: list = field(default_factory=list)

    def estimate(self) -> dict:
        return dict(self.q)

    def execute(self, command) -> None:
        from planning.target_mpc import first_touch

        wall0 = time.perf_counter()
        cloud = self.ip.clearance_points()
        if cloud is not None and self.config.touch_look_ahead_m > 0:
            # The push distance counts from where the fingertip first touches: a handle
            # standing out of the link's box would otherwise make the push that much longer.
            tip = self.ip.config.controller.fingertip_radius
            command = first_touch(
                command,
                cloud,
                radius=tip + self.config.touch_margin_m,
                look_ahead=self.config.touch_look_ahead_m,
            )
        model_points = None
        if self.config.model_clearance_m > 0:
            self.model.set_configuration(self.q)
            model_points = self.model.surface_points_W(self.config.model_clearance_m)
        record = self.ip.run_interaction(command, extra_object_points=model_points)
        # The joint change of the whole interaction: the approach's tracks first (an arm
        # reaching behind a cabinet can brush it and move the joint before the push
        # phase), then the push's, which start afresh (features the approach lost under
        # the arm are found again). A window that does not see a joint leaves it as it was.
        q_mid, approach = dict(self.q), {}
        # The pushed link, when the command names one of the model's perceived links
        # (a model whose links are not named body_<id> gives -1 for all of them).
        named = [b for b in self.model.bodies_with_candidates if self.model.body_id(b) >= 0]
        pushed = next((b for b in named if self.model.body_id(b) == command.link), None)
        before = getattr(record, "approach_tracks", None)
        if before is not None and before.num_frames >= 2 and before.num_features > 0:
            q_mid, approach, _ = observe_change(self.model, self.q, before, self.config)
        q_after, details, labels = observe_change(
            self.model, q_mid, record.tracks, self.config, pushed=pushed
        )
        for name, d in approach.items():
            if d.get("observed") and name in details:
                details[name]["approach_change"] = _change(q_mid[name], self.q.get(name))
        log = PushLog(
            record=record,
            q_before=dict(self.q),
            q_after=dict(q_after),
            details=details,
            labels=labels,
            wall_s=time.perf_counter() - wall0,
            truth=self.truth_fn() if self.truth_fn is not None else None,
        )
        self.pushes.append(log)
        self.q = q_after
        if self.on_push is not None:
            self.on_push(log)


def _change(after, before):
    """The change of a joint value (a float), or None for a floating body's pose."""
    if np.ndim(after) == 0 and before is not None and np.ndim(before) == 0:
        return float(after) - float(before)
    return None


def run_closed_loop(
    ip,
    model,
    q0: dict,
    target,
    *,
    planner: str = "mpc",
    budget: int = 10,
    mpc_config=None,
    reperception: ReperceptionConfig | None = None,
    truth_fn=None,
    on_push=None,
):
    """Plans, pushes in the station, re-perceives and re-plans until done.

    Args:
        ip: an :class:`~diagrams.interactive_perception.InteractivePerception` (the
            station, tracker, controller and perception chain), in its current state.
        model: the discovered :class:`~planning.target_mpc.TargetModel`.
        q0: the configuration estimate now (model coordinates).
        target: a target string or mapping (validated against the model).
        planner: "mpc" (:func:`planning.target_mpc.manipulate`) or "reactive"
            (:func:`planning.target_mpc.reactive_push`).
        budget: the most pushes.
        mpc_config: a :class:`~planning.target_mpc.TargetMpcConfig`.
        reperception: the re-perception parameters.
        truth_fn: evaluation only: called after each push, returns true joint values
            (stored in the logs, never used to plan).
        on_push: called with each :class:`PushLog`.

    Returns:
        ``(result, pushes)``: the :class:`~planning.target_mpc.ManipulationResult` and the
        :class:`PushLog` list.

    Raises:
        ValueError: an unknown planner, a bad target or budget.
    """
    from planning.target_mpc import manipulate, reactive_push

    loops = {"mpc": manipulate, "reactive": reactive_push}
    if planner not in loops:
        raise ValueError(f"planner: expected one of {sorted(loops)}, got {planner!r}")
    loop = _Loop(
        ip=ip,
        model=model,
        q=dict(q0),
        config=reperception or ReperceptionConfig(),
        truth_fn=truth_fn,
        on_push=on_push,
    )
    result = loops[planner](
        model, loop.estimate, loop.execute, target, budget=budget, config=mpc_config
    )
    blind = [
        k + 1
        for k, (log, rec) in enumerate(zip(loop.pushes, result.history, strict=True))
        if not log.details.get(rec.plan.joint, {}).get("observed", False)
    ]
    if blind and not result.reached:
        # A push whose joint was not re-perceived counts as no motion (a stall): say so.
        note = (
            f"; the pushed joint was not re-perceived after push(es) {blind} (fewer than "
            f"{loop.config.min_features} features on its link tracked through the push)"
        )
        result = dataclasses.replace(result, message=result.message + note)
    return result, loop.pushes


# --------------------------------------------------------------------------- evaluation


def link_truth_from_pushes(pushes, truth, link_names) -> dict[str, str]:
    """Evaluation only: the true body under most of each model link's features.

    Args:
        pushes: the :class:`PushLog` list (their records hold the first label image).
        truth: the object's ``ObjectGroundTruth``.
        link_names: ``model.bodies_with_candidates`` (the names the labels index).

    Returns:
        Model link name -> true body name ("world" for no object body).
    """
    from diagrams.report import ground_truth_body_names

    fake = [
        SimpleNamespace(
            first_label_image=p.record.first_label_image, tracks=p.record.tracks, labels=p.labels
        )
        for p in pushes
    ]
    names = ground_truth_body_names(fake, truth) if fake else {}
    return {link_names[k]: v for k, v in names.items() if 0 <= k < len(link_names)}


def true_joint_alignment(model, q0: dict, link_truth: dict, truth) -> dict:
    """Evaluation only: which true joint each model joint is, and the sign between them.

    A model joint is the true joint between the true bodies of its links (either way
    round; reversed: the sign flips; a child matched with another parent, e.g. the static
    background, also counts; every body welded to the world counts as the world); the sign
    is that of the model's child motion per unit coordinate along the true axis.

    Args:
        model: the :class:`~planning.target_mpc.TargetModel`.
        q0: the configuration estimate where the axes are compared.
        link_truth: model link name -> true body name (e.g. from
            :func:`link_truth_from_pushes`).
        truth: the object's ``ObjectGroundTruth`` at ``q0``.

    Returns:
        Model joint name -> ``(true joint name, sign)`` for the joints that were matched.
    """
    # Bodies welded to the world (a cabinet, the static left door of a cupboard) are all
    # "the world": a model link whose features are mostly on the left door is the static
    # background the true slide's cabinet belongs to.
    fixed = {b.name for b in truth.bodies if b.fixed_to_world}

    def canon(body):
        return "world" if body is None or body in fixed else body

    out = {}
    for name, info in model.joints.items():
        tc = link_truth.get(info.child)
        tp = canon(link_truth.get(info.parent))
        if tc is None:
            continue
        tc = canon(tc)
        match, flip, exact = None, 1.0, False
        for j in truth.joints:
            if j.type != info.type or exact:
                continue
            jc, jp = canon(j.child), canon(j.parent)
            if jc == tc and jp == tp:
                match, flip, exact = j, 1.0, True
            elif jp == tc and jc == tp:
                match, flip, exact = j, -1.0, True
            elif jc == tc and jc != "world" and match is None:
                match, flip = j, 1.0
        if match is None:
            continue
        motion = model.joint_motion_W(name, q0)
        axis = np.asarray(match.axis_W, dtype=float)
        part = motion[:3] if info.type == "revolute" else motion[3:]
        sign = 1.0 if float(part @ axis) >= 0 else -1.0
        out[name] = (match.name, sign * flip)
    return out


# --------------------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the manipulate options to ``parser``."""
    parser.add_argument(
        "--object", required=True, help="catalog object name, or a .sdf/.urdf model file"
    )
    parser.add_argument(
        "--object-pose",
        default=None,
        help="X,Y,Z,ROLL,PITCH,YAW (m, degrees) of the object's model frame; default: the "
        "catalog pose, or 0.6,0,0,0,0,0 for a model file",
    )
    parser.add_argument(
        "--target",
        action="append",
        required=True,
        help="[JOINT=]VALUE[deg|rad|cm|mm|m] in the discovered model's coordinates "
        "(repeatable; a bare VALUE when the model has one joint)",
    )
    parser.add_argument(
        "--model", default=None, help="a model.sdf written by ipm explore (default: explore first)"
    )
    parser.add_argument(
        "--mode",
        choices=("rgbd",),
        default="rgbd",
        help="perception mode (rgbd: the re-perception needs metric depth)",
    )
    parser.add_argument(
        "--planner", choices=("mpc", "reactive"), default="mpc", help="default: mpc"
    )
    parser.add_argument("--pushes", type=int, default=10, help="manipulation push budget")
    parser.add_argument(
        "--explore-pushes", type=int, default=10, help="exploration push budget (no --model)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random choices")
    parser.add_argument("--out", default="manipulate_out", help="output folder")
    parser.add_argument(
        "--meshcat", action="store_true", help="show the run in Meshcat and save replay.html"
    )
    parser.add_argument("--width", type=int, default=640, help="camera width, px")
    parser.add_argument("--height", type=int, default=480, help="camera height, px")
    parser.add_argument("--fps", type=float, default=30.0, help="camera rate, frames per s")
    parser.add_argument("--max-features", type=int, default=500, help="features per push")


def _check_args(args) -> None:
    for name in ("pushes", "explore_pushes", "width", "height", "max_features"):
        if int(getattr(args, name)) < 1:
            raise ValueError(
                f"--{name.replace('_', '-')}: expected >= 1, got {getattr(args, name)}"
            )
    if int(args.seed) < 0:
        raise ValueError(f"--seed: expected >= 0, got {args.seed}")
    if not math.isfinite(float(args.fps)) or float(args.fps) <= 0:
        raise ValueError(f"--fps: expected a positive number, got {args.fps}")


def _target_text(args) -> str:
    from planning.targets import check_target_syntax

    text = ", ".join(str(t) for t in args.target)
    try:
        check_target_syntax(text)
    except ValueError as e:
        raise ValueError(f"--target: {str(e).removeprefix('text: ')}") from e
    return text


def _check_target(model, text: str) -> dict:
    from planning.target_mpc import check_target

    try:
        return check_target(model, text)
    except ValueError as e:
        message = str(e)
        for prefix in ("text: ", "target: "):
            message = message.removeprefix(prefix)
        raise ValueError(f"--target: {message}") from e


def run(args: argparse.Namespace) -> int:
    """Runs ``ipm manipulate``; returns 0 when the target was reached, 1 when not.

    Raises:
        ValueError: bad options (unknown object, a model file missing or not parsing, a
            target for a joint the model lacks, outside the observed range, bad units or
            numbers); reported by ``ipm`` as one line, exit 2.
        OSError: the output folder cannot be written (exit 2).
    """
    from diagrams.explore import (
        DEFAULT_FILE_POSE,
        abort_out_dir,
        parse_pose,
        prepare_out_dir,
    )
    from diagrams.objects import get_object, object_names

    _check_args(args)
    text = _target_text(args)
    obj = get_object(args.object)  # ValueError: unknown, missing or unparsable
    is_file = args.object not in object_names()
    pose = parse_pose(args.object_pose) if args.object_pose is not None else None
    if pose is None and is_file:
        pose = list(DEFAULT_FILE_POSE)
    model = None
    target = None
    if args.model is not None:
        model = load_target_model(args.model)
        target = _check_target(model, text)
    out, staging, created = prepare_out_dir(args.out)
    try:
        status = _manipulate(args, obj, pose, text, model, target, out, staging)
    except BaseException:
        abort_out_dir(staging, out, created)
        raise
    return status


def _json_q(q: dict) -> dict:
    out = {}
    for k, v in q.items():
        out[k] = np.asarray(v).tolist() if np.ndim(v) else float(v)
    return out


def _manipulate(args, obj, pose, text, model, target, out: Path, staging: Path) -> int:
    from diagrams.explore import commit_out_dir
    from diagrams.interactive_perception import ExploreConfig, build_interactive_perception
    from diagrams.overlays import save_interaction_overlays
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
    from perception.tracking import TrackerConfig
    from planning.target_mpc import TargetMpcConfig, target_model_from_kinematic_model
    from planning.targets import format_target

    wall0 = time.perf_counter()
    scenario = Scenario(
        objects=[ObjectPlacement(name=args.object, pose=pose)],
        camera=CameraConfig(width=int(args.width), height=int(args.height), fps=float(args.fps)),
        random_seed=int(args.seed),
    )
    config = ExploreConfig(
        mode=args.mode,
        max_pushes=int(args.explore_pushes),
        seed=int(args.seed),
        tracker=TrackerConfig(max_features=int(args.max_features)),
    )
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        print(f"ipm manipulate: Meshcat at {meshcat.web_url()}", flush=True)
    ip = build_interactive_perception(scenario, config=config, meshcat=meshcat)
    if meshcat is not None:
        meshcat.StartRecording()
    key = next(iter(ip.station.objects))
    catalog_obj, instances = ip.station.objects[key]
    plant = ip.station.plant

    def truth_now():
        ctx = plant.GetMyContextFromRoot(ip.context)
        return catalog_obj.ground_truth(plant, ctx, instances)

    cam = ip.station.camera
    explored = model is None
    if explored:
        print(
            f"ipm manipulate: exploring {obj.name} first (at most {config.max_pushes} pushes, "
            f"camera {cam.width}x{cam.height})",
            flush=True,
        )
        ip.run(
            on_interaction=lambda rec: print(
                f"  explore {rec.index + 1}: {rec.phase}; model: {len(rec.model.joints)} joints",
                flush=True,
            )
        )
        if not ip.model.ok:
            raise ValueError(f"exploring found no model ({ip.model.message}); nothing to move")
        try:
            model = target_model_from_kinematic_model(ip.model)
        except ValueError as e:
            raise ValueError(f"exploring found no movable joint ({e})") from e
        target = _check_target(model, text)
        last = ip.records[-1].tracks if ip.records else None
        q0 = initial_estimate(ip.model, model, last)
    else:
        q0 = {name: 0.0 for name in model.joints}
        model.set_configuration(q0)
        for body in model.floating_bodies:
            q0[body] = model.body_pose_W(body).GetAsMatrix4()
    truth_start = truth_now()
    true_start = {j.name: float(j.q) for j in truth_start.joints if math.isfinite(j.q)}
    mpc = TargetMpcConfig()
    types = model.joint_types()
    print(
        f"ipm manipulate: {obj.name}, {args.planner}, target "
        + ", ".join(f"{n}={format_target(v, types[n])}" for n, v in target.items())
        + ", from "
        + ", ".join(f"{n}={format_target(q0[n], types[n])}" for n in target),
        flush=True,
    )

    def progress(log: PushLog) -> None:
        k = len(log.record.tracks.ids)
        moved = ", ".join(
            f"{n} {format_target(log.q_after[n] - log.q_before[n], types[n])}" for n in target
        )
        print(
            f"  push {len(logs_seen) + 1}: {log.record.phase}; {k} features; observed {moved}"
            f" ({log.wall_s:.0f} s)",
            flush=True,
        )
        logs_seen.append(log)

    logs_seen: list = []
    result, pushes = run_closed_loop(
        ip,
        model,
        q0,
        target,
        planner=args.planner,
        budget=int(args.pushes),
        mpc_config=mpc,
        truth_fn=lambda: {j.name: float(j.q) for j in truth_now().joints if math.isfinite(j.q)},
        on_push=progress,
    )
    link_names = list(model.bodies_with_candidates)
    link_truth = link_truth_from_pushes(pushes, truth_start, link_names)
    align = true_joint_alignment(model, q0, link_truth, truth_start)
    true_end = {j.name: float(j.q) for j in truth_now().joints if math.isfinite(j.q)}

    def true_model(joint, truth_values):
        if joint not in align or align[joint][0] not in truth_values:
            return None
        name, sign = align[joint]
        return q0[joint] + sign * (truth_values[name] - true_start[name])

    files = []
    push_json = []
    for k, (log, rec) in enumerate(zip(pushes, result.history, strict=True)):
        plan = rec.plan
        joint = plan.joint
        files += save_interaction_overlays(
            staging,
            f"push_{k + 1:02d}",
            tracks=log.record.tracks,
            labels=log.labels,
            model=None,
            before=log.record.first_rgb,
            after=log.record.last_rgb,
        )
        push_json.append(
            {
                "index": k,
                "joint": joint,
                "distance_m": float(plan.command.distance),
                "contact_W": np.asarray(plan.command.contact_point_W).tolist(),
                "direction_W": np.asarray(plan.command.direction_W).tolist(),
                "planned_change": float(plan.q_predicted - plan.q[joint])
                if math.isfinite(plan.q_predicted)
                else float(plan.unit_motion),
                "observed_change": float(log.q_after[joint] - log.q_before[joint]),
                "true_change": (
                    None
                    if (a := true_model(joint, log.truth or {})) is None
                    else float(a - (true_model(joint, pushes[k - 1].truth) if k else q0[joint]))
                ),
                "phase": log.record.phase,
                "status": log.record.status,
                "reperception": log.details,
                "wall_time_s": log.wall_s,
            }
        )
    final_true = {n: true_model(n, true_end) for n in target}
    errors_true = {n: (None if v is None else target[n] - v) for n, v in final_true.items()}
    if meshcat is not None:
        from diagrams.station import save_meshcat_replay

        save_meshcat_replay(meshcat, staging / "replay.html")
        files.append("replay.html")
    report = {
        "schema": SCHEMA,
        "version": VERSION,
        "command": "manipulate",
        "object": obj.name,
        "model": str(args.model) if args.model else None,
        "explored": explored,
        "planner": args.planner,
        "units": "rad for revolute, m for prismatic joints; model coordinates",
        "target": dict(target),
        "joint_types": types,
        "observed_ranges": {n: [j.lower, j.upper] for n, j in model.joints.items()},
        "initial_estimate": _json_q({n: q0[n] for n in model.joints}),
        "final_estimate": _json_q({n: result.q_final[n] for n in model.joints}),
        "final_true": final_true,
        "error_estimated": {n: float(e) for n, e in result.errors.items()},
        "error_true": errors_true,
        "true_joints": {n: list(v) for n, v in align.items()},
        "true_values_start": true_start,
        "true_values_end": true_end,
        "reached": bool(result.reached),
        "stop_reason": result.reason,
        "message": result.message,
        "pushes_used": len(pushes),
        "pushes": push_json,
        "wall_time_s": time.perf_counter() - wall0,
        "files": sorted(set(files)) + ["report.json"],
    }
    text_json = json.dumps(_finite(report), indent=1, allow_nan=False, default=_json_default)
    (staging / "report.json").write_text(text_json)
    commit_out_dir(staging, out)
    print(f"stopped: {result.reason} ({result.message})")
    for n in target:
        est = format_target(result.q_final[n], types[n])
        true = "unknown" if final_true[n] is None else format_target(final_true[n], types[n])
        print(f"  {n}: target {format_target(target[n], types[n])}, estimate {est}, true {true}")
    print(f"report: {out / 'report.json'} ({report['wall_time_s']:.1f} s)")
    return 0 if result.reached else 1


def _finite(value):
    """The report with non-finite floats written as null (JSON has no infinity)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        return _finite(value.tolist())
    return value


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot write {type(value).__name__} as JSON")
