"""Model-based re-perception: a discovered object's joint changes from tracked features.

After a push, the joint configuration of the discovered model
(:class:`planning.target_mpc.TargetModel`) is measured from the camera only, by
registering the model to the features tracked during the push:

- every feature tracked from the first to the last frame of a window is given to the model
  link whose oriented box (at the configuration estimated before, grown to at least 2 cm
  half-thickness; the smallest box where several hold it) contains its first 3-D position
  (from depth, in the world) (:func:`label_features`);
- a floating link's new pose is the RANSAC Kabsch fit of its features' motion;
- then, parents before children, each joint's new value is the one whose model motion of
  the child (the model's forward kinematics, the parent at its new estimate) maps most of
  the child's features from their first to their last positions within ``inlier_m`` (a
  grid search and a bounded Brent refinement of the truncated squared error, then least
  squares over the features that fit). The features that moved are tried first (for a
  one-joint model, also those no link's box claims: the box of a leaf is off by its axis's
  error); features of the table or of another link that fall in a link's box do not pull
  the estimate (:func:`observe_change`);
- joints in series (a chain) are then refitted together to all their children's features,
  each feature carried by whichever link, of those whose boxes hold it, fits it best
  (:func:`_refine_serial_joints`).

One interaction is observed over two windows, the approach's tracks and then the push's
(the tracker restarts when the push phase begins: an approach can brush the object, and
features the approach lost under the arm are found again) (:func:`observe_interaction`).
:class:`systems.configuration_estimator.ConfigurationEstimator` runs this inside a diagram;
:func:`diagrams.manipulate.run_closed_loop` from Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares, minimize_scalar
from scipy.spatial.transform import Rotation

from perception.evidence import CameraView, FeatureTracks
from perception.rgbd import drop_depth_jumps

__all__ = [
    "CameraView",
    "ReperceptionConfig",
    "label_features",
    "observe_change",
    "observe_interaction",
    "pushed_body",
]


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
        rigid_share: when the model's joint motion fits fewer than this share of the
            features that one rigid motion of the moved link fits (RANSAC Kabsch), the
            model's axis is off the real one (a pivot a few mm away: rotating about it
            misplaces the features by more than ``inlier_m``), and the joint change is
            read from that rigid motion instead: its rotation about the joint's axis
            direction (revolute) or its translation along it (prismatic), relative to
            the parent's motion.
        touch_look_ahead_m, touch_margin_m: before each push the contact point moves back
            along the push to the first surface the depth points show in the fingertip's
            path (its radius plus ``touch_margin_m``) up to ``touch_look_ahead_m`` before
            it (:func:`planning.target_mpc.first_touch`); 0 leaves it on the model's box.
        touch_look_forward_m: ... and, for a push on a prismatic joint's child, when no
            surface is there, forward along the push to the first one up to this far
            beyond it (the drawers task: a push planned above a drawer's handle, 4.5 cm in
            front of the real face, stalled three times). Not for revolute joints:
            measured on the laptop, whose re-perception then over-read each turn of the
            screen by ~7 %, the pushes turned it 5 deg each and two of them stopped the
            loop 2.2-2.3 deg short (seeds 0, 1; 0.84 deg without). ``rigid_turns`` has
            since removed that over-read; the forward look was not tried on it again.
        depth_jump_m: a feature's 3-D track ends where its depth jumps along the viewing
            ray by more than this in one frame (:func:`perception.rgbd.drop_depth_jumps`):
            a link that comes toward the camera covers what lies behind it, and LK keeps
            the covered features' image positions while their depth becomes the
            occluder's (the drawers task: a drawer pulled out covered the lower drawer's
            front, whose features then "moved" 17 cm, and the cabinet's pose with them);
            0: off. Pushes move links a few mm a frame.
        rigid_turns, rigid_rms_ratio: where a revolute joint's change is read from the
            rotation of one rigid motion of the features (about the joint's axis
            direction; the pivot's position does not enter) when that motion fits at least
            as many of them as the model's joint motion does and the joint motion's RMS
            error over its inliers is more than ``rigid_rms_ratio`` times the rigid one's
            (with tens of features a right 1-DOF model fits within a few % of a 6-DOF one;
            a pivot a few mm off shows as more): "parent" (the default) when the features
            are those of a pushed free parent, the child held still, "always" also for a
            joint's child, "never": only when the joint motion fits fewer than
            ``rigid_share`` of the features. Measured (benchmarks/results/tasks.md, session
            12): the laptop's screen, its model hinge a few mm off, over-read each turn by
            ~6 % (-12.68 deg for -11.91; rigid -11.83), RMS ratios 1.17-2.89; the scissors'
            blades, where the rigid rotation under-read by 5-7 % and the joint motion was
            within 2 %, 1.03-1.08; the office door's leaf (child side) 1.04. The child side
            is not the default because its readings were not compared over enough pushes.
        serial_refit: refit observed joints in series together, to all their children's
            features (see :func:`_refine_serial_joints`); False: one by one only.
        unmix_free_parents: once the joints are fitted, the features given to a joint's
            floating parent (by its box) that the child's fitted motion carries within
            ``inlier_m``, and closer by a quarter of it than the parent's fitted motion
            does, go to the child; the parent is fitted again without them and the joint with them
            (:func:`_unmix_free_parents`). A blade's box is widened to ``box_min_half_m``
            and holds the other blade's features near the pivot, which turn the still
            blade's fit with the pushed one: the one-diagram scissors test's estimate
            lagged the truth by 1.03 deg, 0.42 with this (benchmarks/results/tasks.md,
            session 19). Off by default until the tasks' ten seeds are run with it.
        model_clearance_m: the controller's clearance cloud also gets points this far
            apart on the model's link boxes at the current estimate
            (:meth:`planning.target_mpc.TargetModel.surface_points_W`): the camera does not
            see what the parked arm hides (after a retract in front of a door, the leaf's
            top edge, which the next approach must rise over); 0: depth points only.
        find_again, find_again_gate_m: given the camera's view at an interaction's end
            (:class:`CameraView`; :func:`observe_interaction`), the features of the
            interaction's first frame are looked for again in it where the windows'
            estimate moved them (:func:`_found_again`), and the change is estimated from
            those two frames too; a feature counts only when its depth puts it within
            ``find_again_gate_m`` of its prediction. False: the windows' tracks only. The
            search is repeated from each new estimate, up to ``find_again_rounds`` times,
            while it finds more; where fewer than ``find_again_share`` of a link's
            first-frame features were found, its joint is searched for by the features
            that values around the estimate find (the features found near a joint that
            turned far past its estimate had read no turn: a planar chain's middle link,
            -0.01 deg read for -16.27).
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
    rigid_share: float = 0.6
    touch_look_ahead_m: float = 0.06
    touch_look_forward_m: float = 0.06
    rigid_turns: str = "parent"
    rigid_rms_ratio: float = 1.12
    serial_refit: bool = True
    unmix_free_parents: bool = False
    depth_jump_m: float = 0.01
    touch_margin_m: float = 0.003
    model_clearance_m: float = 0.01
    find_again: bool = True
    find_again_gate_m: float = 0.01
    find_again_rounds: int = 3
    find_again_share: float = 0.5

    def __post_init__(self):
        for name in ("inlier_m", "window_rad", "window_m", "moved_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: expected a finite positive value, got {v}")
        for name in (
            "box_inflate_m",
            "box_min_half_m",
            "touch_look_ahead_m",
            "touch_look_forward_m",
            "touch_margin_m",
            "depth_jump_m",
            "model_clearance_m",
        ):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name}: expected a finite value >= 0 in m, got {v}")
        if not (math.isfinite(self.held_mass_ratio) and self.held_mass_ratio > 0):
            raise ValueError(
                f"held_mass_ratio: expected a positive ratio, got {self.held_mass_ratio}"
            )
        if not 0 < self.rigid_share <= 1:
            raise ValueError(f"rigid_share: expected a share in (0, 1], got {self.rigid_share}")
        if not 0 < self.held_fraction <= 1:
            raise ValueError(f"held_fraction: expected a share in (0, 1], got {self.held_fraction}")
        if int(self.min_features) < 3:
            raise ValueError(f"min_features: expected an integer >= 3, got {self.min_features}")
        if int(self.ransac_iterations) < 1:
            raise ValueError(
                f"ransac_iterations: expected an integer >= 1, got {self.ransac_iterations}"
            )
        if not (math.isfinite(self.rigid_rms_ratio) and self.rigid_rms_ratio >= 1):
            raise ValueError(
                f"rigid_rms_ratio: expected a finite ratio >= 1, got {self.rigid_rms_ratio}"
            )
        if self.rigid_turns not in ("never", "parent", "always"):
            raise ValueError(
                f"rigid_turns: expected 'never', 'parent' or 'always', got {self.rigid_turns!r}"
            )
        if int(self.grid) < 3:
            raise ValueError(f"grid: expected an integer >= 3, got {self.grid}")
        if not isinstance(self.find_again, bool):
            raise ValueError(f"find_again: expected True or False, got {self.find_again!r}")
        if not 0 < float(self.find_again_share) <= 1:
            raise ValueError(
                f"find_again_share: expected a share in (0, 1], got {self.find_again_share}"
            )
        if int(self.find_again_rounds) < 1:
            raise ValueError(
                f"find_again_rounds: expected an integer >= 1, got {self.find_again_rounds}"
            )
        gate = float(self.find_again_gate_m)
        if not (math.isfinite(gate) and gate > 0):
            raise ValueError(f"find_again_gate_m: expected a finite positive value, got {gate}")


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
    volume, names = _box_volumes(model, q, p_W, inflate=inflate, min_half=min_half)
    return _smallest_box(volume), names


def _box_volumes(model, q, p_W, *, inflate: float, min_half: float):
    """(N, len(names)) volume of the smallest box of each link holding each point (inf:
    in none of that link's boxes), and the link names; see :func:`label_features`."""
    p_W = np.asarray(p_W, dtype=float)
    if p_W.ndim != 2 or p_W.shape[1] != 3:
        raise ValueError(f"p_W: expected (N, 3) points, got shape {p_W.shape}")
    model.set_configuration(q)
    names = list(model.bodies_with_candidates)
    volume = np.full((len(p_W), len(names)), np.inf)
    finite = np.isfinite(p_W).all(axis=1)
    for k, name in enumerate(names):
        for R, p, half in model.body_boxes_W(name):
            grown = np.maximum(np.asarray(half, dtype=float), min_half) + inflate
            local = (p_W[finite] - p) @ R
            inside = np.all(np.abs(local) <= grown, axis=1)
            v = float(np.prod(2.0 * grown))
            rows = np.flatnonzero(finite)[inside]
            volume[rows, k] = np.minimum(volume[rows, k], v)
    return volume, names


def _smallest_box(volume: np.ndarray) -> np.ndarray:
    """Per row of :func:`_box_volumes`'s volumes, the link of the smallest box (-1: none)."""
    labels = np.full(len(volume), -1, dtype=np.int64)
    if volume.shape[1]:
        best = np.argmin(volume, axis=1)
        held = np.isfinite(volume[np.arange(len(volume)), best])
        labels[held] = best[held]
    return labels


def _robust_rigid(P: np.ndarray, Q: np.ndarray, config: ReperceptionConfig):
    """RANSAC (3-point Kabsch) fit of ``Q ~ R P + t``, refitted on the features that fit.

    Returns:
        (4x4 transform, rms error of the fitting features in m, number of features
        within ``inlier_m`` of it).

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
    # The features within inlier_m of the fit (not the mask: with fewer than 3 that fit
    # any sample, the fit falls back to all of them, and all scattered features counted).
    inliers = int(np.count_nonzero(err <= config.inlier_m))
    return X, float(np.sqrt(np.mean(err[mask] ** 2))), inliers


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
    model,
    q,
    tracks,
    config: ReperceptionConfig | None = None,
    *,
    pushed: str | None = None,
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
    q_before = _full_configuration(model, q)
    labels_all = np.full(tracks.num_features, -1, dtype=np.int64)
    details: dict[str, dict] = {}
    q_after = dict(q_before)
    if tracks.num_frames < 2 or tracks.num_features == 0:
        for name in [*model.floating_bodies, *model.joints]:
            details[name] = {"observed": False, "features": 0, "inliers": 0, "rms_m": None}
        return q_after, details, labels_all
    if config.depth_jump_m > 0:
        tracks = drop_depth_jumps(tracks, max_step_m=config.depth_jump_m)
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
    volume, names = _box_volumes(
        model, q_before, p0, inflate=config.box_inflate_m, min_half=config.box_min_half_m
    )
    labels = _smallest_box(volume)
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
            how = "joint"
            if len(own) >= config.min_features:
                fit = _fit_parent_change(model, name, q_before, p0[own], p1[own], config)
                rigid = _rigid_joint_change(
                    model, name, q_before, q_before, p0[own], p1[own], config, moved="parent"
                )
                if _take_rigid(fit, rigid, info, config, side="parent"):
                    fit, how = rigid, "rigid"
            if fit is not None and fit[2] >= config.min_features:
                value, rms, n, X_WP = fit
                q_after[name] = value
                q_after[info.parent] = X_WP
                record.update(
                    observed=True,
                    inliers=int(n),
                    rms_m=rms,
                    features=int(len(own)),
                    side="parent",
                    fit=how,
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
        used = sel
        cand = np.union1d(sel[moved[sel]], spare)
        if len(cand) >= config.min_features:
            fit = _fit_joint_change(model, name, q_before, q_after, p0[cand], p1[cand], config)
            if fit is not None and fit[2] < config.min_features:
                fit = None
            elif fit is not None:
                used = cand
                record.update(moved_features=int(len(cand)))
        if fit is None and len(sel) >= config.min_features:
            fit = _fit_joint_change(model, name, q_before, q_after, p0[sel], p1[sel], config)
        how = "joint"
        if len(used) >= config.min_features:
            # One rigid motion of the same features fitting many more of them than the
            # model's joint motion: the model's axis is off the real one.
            rigid = _rigid_joint_change(
                model, name, q_before, q_after, p0[used], p1[used], config, moved="child"
            )
            if _take_rigid(fit, rigid, info, config, side="child"):
                fit, how = rigid[:3], "rigid"
        if fit is not None and fit[2] < config.min_features:
            # No joint change explains enough of them: the joint is not observed (a
            # change fitted to one feature out of 33 read -22 degrees for -0.3).
            record.update(inliers=int(fit[2]))
            fit = None
        if fit is None:
            continue
        value, rms, n = fit
        q_after[name] = value
        record.update(observed=True, inliers=int(n), rms_m=rms, fit=how)
    for body in pushed_parents & set(model.floating_bodies):
        sel = (features_of(body), features_of(pushed))
        _check_held_parent(model, body, pushed, q_before, q_after, p0, p1, sel, details, config)
    _refine_serial_joints(
        model,
        q_before,
        q_after,
        p0,
        p1,
        features_of,
        np.isfinite(volume),
        details,
        config,
        pushed=pushed,
    )
    if config.unmix_free_parents:
        _unmix_free_parents(model, q_before, q_after, p0, p1, features_of, details, config)
    model.set_configuration(q_before)
    return q_after, details, labels_all


def _body_motion(model, body: str, q_before, q_after) -> np.ndarray:
    """The world motion ``X_WB(q_after) X_WB(q_before)^-1`` of a link, 4x4."""
    model.set_configuration(q_before)
    X0 = model.body_pose_W(body).GetAsMatrix4()
    model.set_configuration(q_after)
    X1 = model.body_pose_W(body).GetAsMatrix4()
    return X1 @ np.linalg.inv(X0)


def _moved_by(T: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """How far the motion ``T`` leaves each feature from its last position, m."""
    return np.linalg.norm(p0 @ T[:3, :3].T + T[:3, 3] - p1, axis=1)


def _unmix_free_parents(model, q_before, q_after, p0, p1, features_of, details, config):
    """Gives a floating parent's features that its child's motion explains to the child.

    For each observed joint whose parent is a floating body observed by its own rigid fit
    (not fitted from a push on it, not held): the parent's features that the child's
    fitted motion carries within ``inlier_m``, and closer by a quarter of it than the
    parent's fitted motion does, are the child's: its features near the pivot, inside the
    parent's widened box, each within ``inlier_m`` of the parent's motion too, pull the
    parent's least-squares fit along with the child. The parent's motion is fitted again
    without them and the joint's change with the child's features and them; both are kept
    when each still has ``min_features`` inliers. ``q_after`` and ``details`` are updated
    in place (``unmixed``: the features moved over). Without the margin, blades that slid
    as one (a joint change within the noise) gave about half the parent's features to the
    child, and the rest, a biased half, turned the parent's fit by 0.2-0.3 deg.
    """
    for name in _topological_joints(model):
        info = model.joints[name]
        parent, child = info.parent, info.child
        record, own_record = details.get(name, {}), details.get(parent, {})
        if parent not in model.floating_bodies or not record.get("observed"):
            continue
        if record.get("side") == "parent" or not own_record.get("observed"):
            continue
        if "by_joint" in own_record or "held" in own_record:
            continue
        own = features_of(parent)
        if len(own) < config.min_features:
            continue
        off_parent = _moved_by(_body_motion(model, parent, q_before, q_after), p0[own], p1[own])
        off_child = _moved_by(_body_motion(model, child, q_before, q_after), p0[own], p1[own])
        go = (off_child + 0.25 * config.inlier_m < off_parent) & (off_child <= config.inlier_m)
        keep = own[~go]
        if not go.any() or len(keep) < config.min_features:
            continue
        try:
            T, rms, n = _robust_rigid(p0[keep], p1[keep], config)
        except ValueError:
            continue
        if n < config.min_features:
            continue
        trial = dict(q_after)
        trial[parent] = T @ np.asarray(q_before[parent], dtype=float)
        sel = np.union1d(features_of(child), own[go])
        fit = _fit_joint_change(model, name, q_before, trial, p0[sel], p1[sel], config)
        if fit is None or fit[2] < config.min_features:
            continue
        q_after[parent], q_after[name] = trial[parent], fit[0]
        own_record.update(features=int(len(keep)), inliers=int(n), rms_m=rms)
        own_record["unmixed"] = int(np.count_nonzero(go))
        record.update(inliers=int(fit[2]), rms_m=fit[1], unmixed=int(np.count_nonzero(go)))


def _full_configuration(model, q) -> dict:
    """``q`` checked, with every joint (0 when missing) and floating body (its pose in the
    model when missing); leaves the model at it."""
    full = dict(model.check_configuration(q))
    for name in model.joints:
        full.setdefault(name, 0.0)
    model.set_configuration(full)
    for name in model.floating_bodies:
        if name not in full:
            full[name] = model.body_pose_W(name).GetAsMatrix4()
    return full


def _found_again(model, q_before, q_after, tracks, labels, names, view, *, gate_m, only=None):
    """The tracks with their last frame completed from ``view`` (see ``find_again``;
    ``gate_m``: ``find_again_gate_m``; ``only``: these links' features only, or all): the
    features valid in the first frame and not in the last are looked for.

    Each link's features are predicted where the estimated change moved them (the link's
    pose at ``q_after`` against ``q_before``), and looked for by LK from the tracks' first
    image, warped by the homography that motion induces through the plane of the link's
    first-frame points (:func:`perception.tracking.find_again`); a feature found counts
    when the depth under it puts it within ``find_again_gate_m`` of its prediction.

    Returns:
        None when nothing was found, else ``(tracks, found)``: the tracks, and link name
        -> the number of its features found again.
    """
    from perception.tracking import backproject, find_again

    T = tracks.num_frames
    if T < 2:
        return None
    X_WC = np.asarray(tracks.X_WC, dtype=float)
    X_CW = np.linalg.inv(X_WC)
    K = np.asarray(tracks.K, dtype=float)
    xyz = np.array(tracks.xyz, dtype=float)
    start = tracks.valid[:, 0] & np.isfinite(xyz[:, 0]).all(axis=1) & (labels >= 0)
    end = tracks.valid[:, -1] & np.isfinite(xyz[:, -1]).all(axis=1)
    wanted = start & ~end
    if not wanted.any():
        return None
    depth = np.asarray(view.depth, dtype=float)
    uv = np.array(tracks.uv, dtype=float)
    valid = np.array(tracks.valid)
    colors = np.array(tracks.colors)
    found: dict[str, int] = {}
    for k, name in enumerate(names):
        if only is not None and name not in only:
            continue
        own = np.flatnonzero(start & (labels == k))
        rows = np.flatnonzero(wanted & (labels == k))
        if len(rows) == 0 or len(own) < 3:
            continue
        model.set_configuration(q_before)
        X_before = model.body_pose_W(name).GetAsMatrix4()
        model.set_configuration(q_after)
        X_after = model.body_pose_W(name).GetAsMatrix4()
        T_C = X_CW @ X_after @ np.linalg.inv(X_before) @ X_WC  # the motion, camera frame
        R, t = T_C[:3, :3], T_C[:3, 3]
        pred = xyz[rows, 0] @ R.T + t
        if np.any(pred[:, 2] <= 0):
            continue
        guess = (pred @ K.T)[:, :2] / pred[:, 2:3]
        # The plane n . X = d of the link's first-frame points induces the homography
        # K (R + t n^T / d) K^-1 of its motion.
        pts = xyz[own, 0]
        centre = pts.mean(axis=0)
        normal = np.linalg.svd(pts - centre, full_matrices=False)[2][-1]
        d = float(normal @ centre)
        warp = None
        if abs(d) > 1e-6:
            warp = K @ (R + np.outer(t, normal) / d) @ np.linalg.inv(K)
        try:
            uv1, ok = find_again(
                tracks.first_image, view.rgb, uv[rows, 0], guess, warp=warp, mask=view.mask
            )
        except ValueError:
            continue
        if not ok.any():
            continue
        ij = np.rint(uv1[ok]).astype(int)
        z = depth[ij[:, 1], ij[:, 0]]
        p = np.full((len(rows), 3), np.nan)
        p[ok] = backproject(K, uv1[ok], z)
        good = ok & np.isfinite(p).all(axis=1)
        good[good] = np.linalg.norm(p[good] - pred[good], axis=1) <= gate_m
        if not good.any():
            continue
        r = rows[good]
        uv[r, -1] = uv1[good]
        xyz[r, -1] = p[good]
        valid[r, -1] = True
        ij = np.rint(uv1[good]).astype(int)
        colors[r, -1] = np.asarray(view.rgb)[ij[:, 1], ij[:, 0]]
        found[name] = int(good.sum())
    model.set_configuration(q_before)
    if not found:
        return None
    out = replace(tracks, uv=uv, valid=valid, xyz=xyz.astype(tracks.xyz.dtype), colors=colors)
    return out, found


def _take_rigid(fit, rigid, info, config, *, side: str) -> bool:
    """Whether the rigid reading replaces the joint fit (see ``rigid_turns``; ``side``:
    "parent" or "child", whose features they are)."""
    if rigid is None:
        return False
    if fit is None or fit[2] < config.rigid_share * rigid[2]:
        return True
    wanted = config.rigid_turns == "always" or config.rigid_turns == side
    if not (wanted and info.type == "revolute" and rigid[2] >= fit[2]):
        return False
    if side == "child" and rigid[2] < 3 * config.min_features:
        return False  # a few features' rigid rotation is noisier than the joint's motion
    return (
        fit[1] is not None and rigid[1] is not None and fit[1] > config.rigid_rms_ratio * rigid[1]
    )


def _refine_serial_joints(
    model, q_before, q_after, p0, p1, features_of, holders, details, config, *, pushed=None
):
    """Refits the observed joints and the joints they hang from together, to all their
    children's features at once (a chain: a joint whose parent is another's child).

    Fitted one by one, from the root out, a link whose features the arm hides (the
    pushed link of a chain, 8-10 features left) gives its joint a change a degree or two
    off, and its child's joint, fitted relative to that, inherits the error (planar
    chain task: -7.84 deg read for -9.44, and +1.50 for -1.82 on the next joint), or
    too few of them fit any change and the next joint takes the whole turn. The last
    child's features fix both: its motion is one rigid motion that the joint values
    together must make (a joint not observed on its own is observed through them).
    Each feature is carried by whichever link, of those whose boxes hold it
    (``holders``: (N, len(model.bodies_with_candidates)) bool), its motion fits best:
    where a chain's links overlap at their joint, the parent's features lie in the
    child's smaller box, move with the parent, and had pulled the child's joint toward
    the parent's motion (planar chain task: -8.39 deg read for -11.55, 15 of the pushed
    link's 34 features its parent's). Robust least squares (``soft_l1`` at ``inlier_m``)
    from the one-by-one values; kept when it brings at least as many features within
    ``inlier_m``. Updates ``q_after`` and ``details`` (``fit="serial"``) in place.
    """
    if not config.serial_refit:
        return
    chosen = set()
    for name in model.joints:
        if details.get(name, {}).get("observed"):  # the joint and its ancestors
            chosen.update(model.ancestor_joints(model.joints[name].child))
    # An ancestor not observed on its own is refitted only when its child is the pushed
    # link (hidden by the arm): a link that is neither seen nor pushed did not move (an
    # office door's model with a spurious slide of its frame in series with the hinge:
    # refitted with the slide, a push that moved nothing read +1.08 deg).
    observed = [
        n
        for n in model.joints
        if n in chosen and (details.get(n, {}).get("observed") or model.joints[n].child == pushed)
    ]
    children = {model.joints[n].child for n in observed}
    if not any(model.joints[n].parent in children for n in observed):
        return  # no two in series (side by side, each is fitted to its own link)
    sel = np.unique(np.concatenate([features_of(model.joints[n].child) for n in observed]))
    if len(sel) == 0:
        return
    names = list(model.bodies_with_candidates)
    held = holders[sel]
    links = [k for k in range(len(names)) if held[:, k].any()]
    model.set_configuration(q_before)
    X_inv = {k: model.body_pose_W(names[k]).inverse().GetAsMatrix4() for k in links}
    P, Q = p0[sel], p1[sel]

    def distances(x):
        model.set_configuration({**q_after, **dict(zip(observed, x, strict=True))})
        out = np.zeros_like(P)
        best = np.full(len(P), np.inf)
        for k in links:
            rows = np.flatnonzero(held[:, k])
            T = model.body_pose_W(names[k]).GetAsMatrix4() @ X_inv[k]
            d = P[rows] @ T[:3, :3].T + T[:3, 3] - Q[rows]
            n = np.linalg.norm(d, axis=1)
            better = n < best[rows]
            best[rows[better]] = n[better]
            out[rows[better]] = d[better]
        return out

    x0 = np.array([float(q_after[n]) for n in observed])
    before = int(np.count_nonzero(np.linalg.norm(distances(x0), axis=1) <= config.inlier_m))
    result = least_squares(
        lambda x: distances(x).ravel(), x0, loss="soft_l1", f_scale=config.inlier_m
    )
    err = np.linalg.norm(distances(result.x), axis=1)
    after = int(np.count_nonzero(err <= config.inlier_m))
    if not (result.success and np.all(np.isfinite(result.x)) and after >= before):
        return
    for name, value in zip(observed, result.x, strict=True):
        q_after[name] = float(value)
        details[name].update(observed=True, fit="serial", serial_inliers=after)


def _check_held_parent(model, body, pushed, q_before, q_after, p0, p1, features, details, config):
    """A pushed child's floating parent, held still so far: its features that the child's
    new pose explains are the child's (the drawer's top, outside the drawer's box but
    inside the free cabinet's: seen only once the drawer came out); if most of the others
    did not move (within ``inlier_m``) it is held, moved only by the slip a rigid fit of
    those at half ``inlier_m`` finds (where there are enough), else its pose is fitted to
    them; either way the child's joint is then refitted. When nine in ten of its features
    went where the child's motion carries them, it moved with the child (the whole object
    turned or slid as one) and its pose is the rigid fit of them all (``with_child``).
    ``features``: the rows of the parent's and the child's features. Updates ``q_after``
    and ``details`` in place."""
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
    with_child = None
    few = min(config.min_features, 0.1 * len(sel))
    if len(rest) < few and len(sel) >= 2 * config.min_features:
        # Nine in ten of its features went where the child's motion carries them: it
        # turned with the child (a pair of pliers pushed on one handle turned whole on the
        # table, 1.1 deg; held, the joint read -1.34 deg for 0.05) or it hardly moved. The
        # rigid fit of them all, at half the inlier distance, tells which.
        try:
            with_child = _robust_rigid(
                p0[sel], p1[sel], replace(config, inlier_m=config.inlier_m / 2)
            )
        except ValueError:
            pass
    if with_child is not None and with_child[2] >= 2 * config.min_features:
        T_body, rms, n = with_child
        record.update(observed=True, inliers=int(n), rms_m=rms, with_child=True)
        rest = sel  # its own features, none of them the child's
    elif len(rest) < config.min_features or np.count_nonzero(still) >= config.held_fraction * len(
        rest
    ):
        record.update(observed=True, inliers=int(np.count_nonzero(still)), held=True)
        calm = rest[still]
        if len(calm) < 2 * config.min_features:
            return
        # Held, but not necessarily still: a cabinet slid 2 mm back under each push of its
        # drawer, within inlier_m, and the drawer's change read 2 mm too much each time.
        # The rigid fit of its still features (at half the inlier distance) gives that slip.
        try:
            T_body, rms, n = _robust_rigid(
                p0[calm], p1[calm], replace(config, inlier_m=config.inlier_m / 2)
            )
        except ValueError:
            return
        if n < 2 * config.min_features:
            return
        centre = p0[calm].mean(axis=0)
        slip = float(np.linalg.norm(T_body[:3, :3] @ centre + T_body[:3, 3] - centre))
        record.update(slip_m=slip)
    else:
        try:
            T_body, rms, n = _robust_rigid(p0[rest], p1[rest], config)
        except ValueError:
            return
        record.update(observed=True, features=int(len(rest)), inliers=n, rms_m=rms)
    q_after[body] = T_body @ np.asarray(q_before[body], dtype=float)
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


def _joint_motion_W(model, name, q) -> np.ndarray:
    """The joint's unit motion in the world at ``q``: the rotation vector (revolute, rad
    per rad) or translation (prismatic, m per m) of its child per unit of the joint."""
    h = 1e-4
    model.set_configuration(q)
    X0 = model.body_pose_W(model.joints[name].child).GetAsMatrix4()
    model.set_configuration({**q, name: float(q[name]) + h})
    X1 = model.body_pose_W(model.joints[name].child).GetAsMatrix4()
    model.set_configuration(q)
    D = X1 @ np.linalg.inv(X0)
    if model.joints[name].type == "revolute":
        return Rotation.from_matrix(D[:3, :3]).as_rotvec() / h
    return D[:3, 3] / h


def _rigid_joint_change(model, name, q_before, q_after, p0, p1, config, *, moved: str):
    """The joint value from one rigid motion of the features of the link that moved.

    ``moved="child"``: the features are the child's, the parent moves as ``q_after`` says
    (the world: not at all); ``moved="parent"``: they are the parent's and the child held
    still. The child's motion relative to the parent's, ``M = T_parent^-1 T_child``, gives
    the change: its rotation vector along the joint's axis (revolute) or its translation
    along it at the features' centroid (prismatic); the pivot's position does not enter.

    Returns:
        ``(value, rms_m, inliers, X_WP)`` (the parent's new 4x4 pose), or None with fewer
        than ``config.min_features`` features or no non-collinear sample.
    """
    if len(p0) < config.min_features:
        return None
    try:
        T, rms, n = _robust_rigid(p0, p1, config)
    except ValueError:
        return None
    info = model.joints[name]
    model.set_configuration(q_before)
    try:
        X_WP0 = model.body_pose_W(info.parent).GetAsMatrix4()
        model.set_configuration(q_after)
        X_WP1 = model.body_pose_W(info.parent).GetAsMatrix4()
    except (RuntimeError, ValueError):  # the world
        X_WP0 = X_WP1 = np.eye(4)
    if moved == "parent":
        T_parent, T_child, X_WP = T, np.eye(4), T @ X_WP0
    else:
        T_parent, T_child, X_WP = X_WP1 @ np.linalg.inv(X_WP0), T, X_WP1
    M = np.linalg.inv(T_parent) @ T_child
    unit = _joint_motion_W(model, name, q_before)
    norm = float(np.linalg.norm(unit))
    if norm < 1e-9:
        return None
    axis = unit / norm
    if info.type == "revolute":
        change = float(Rotation.from_matrix(M[:3, :3]).as_rotvec() @ axis) / norm
    else:  # the displacement of the features' centroid (a small rotation's lever out)
        c = p0.mean(axis=0)
        change = float((M[:3, :3] @ c + M[:3, 3] - c) @ axis) / norm
    model.set_configuration(q_before)
    return float(q_before[name]) + change, rms, n, X_WP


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


def observe_interaction(
    model,
    q,
    approach_tracks,
    push_tracks,
    config: ReperceptionConfig | None = None,
    *,
    pushed: str | None = None,
    final_view: CameraView | None = None,
):
    """Re-perceives the configuration after one interaction: approach window, then push.

    The joint change of the whole interaction is the approach window's (an arm reaching
    behind a cabinet can brush it before the push phase) plus the push window's, which
    starts afresh. A window with fewer than two frames or no features is skipped, and a
    window that does not see a joint leaves it as it was. Given the view at the
    interaction's end (``final_view``; ``config.find_again``), the interaction is also read
    from the approach's first frame to that view (:func:`_span_change`: the arm parked out
    of the view at both ends, a link it hid through the push is seen there, and nothing
    drifts), and that reading replaces the windows' for every joint and floating body it
    observes (their details then have ``read`` "span", ``found_again`` and the windows'
    details under ``window``).

    Args:
        model: the discovered :class:`~planning.target_mpc.TargetModel`.
        q: the configuration estimate before the interaction.
        approach_tracks: the ``FeatureTracks`` from the interaction's start to its push
            phase, or None.
        push_tracks: the ``FeatureTracks`` from the push phase to the end.
        config: the re-perception parameters.
        pushed: the name of the model body the push acted on, if known.
        final_view: the :class:`CameraView` at the push window's last frame, or None.

    Returns:
        ``(q_after, details, labels)`` as :func:`observe_change` for the push window; a
        joint the approach window changed has ``approach_change`` (rad or m) in its details.

    Raises:
        ValueError: tracks without depth or camera pose, a bad configuration or final view.
    """
    config = config or ReperceptionConfig()
    q_mid, approach = dict(q), {}
    if (
        approach_tracks is not None
        and approach_tracks.num_frames >= 2
        and approach_tracks.num_features > 0
    ):
        q_mid, approach, _ = observe_change(model, q, approach_tracks, config)
    q_after, details, labels = observe_change(model, q_mid, push_tracks, config, pushed=pushed)
    for name, d in approach.items():
        if d.get("observed") and name in details:
            before, mid = q.get(name), q_mid[name]
            if before is not None and np.ndim(mid) == 0 and np.ndim(before) == 0:
                details[name]["approach_change"] = float(mid) - float(before)
    if final_view is not None:
        final_view.check(push_tracks.image_size)
    if final_view is not None and config.find_again and approach_tracks is not None:
        span = _span_change(
            model, q, q_after, approach_tracks, push_tracks, final_view, config, pushed
        )
        if span is not None:
            q_span, span_details = span
            q_after = dict(q_after)
            for name, d in span_details.items():
                if name not in details or not d.get("observed"):
                    continue
                # The span's reading: no arm in front of the link at either end, no drift.
                window = {k: v for k, v in details[name].items() if k != "approach_change"}
                details[name] = {**d, "read": "span", "window": window}
                q_after[name] = q_span[name]
    return q_after, details, labels


def _span_change(model, q, q_after, approach_tracks, push_tracks, view, config, pushed):
    """The interaction's change from the approach's first frame to ``view``.

    The features of the approach's first frame, before the arm came, are found again in
    the view at the end, where ``q_after`` (the two windows' estimate) puts them; the
    change is then estimated from those two frames alone.

    Returns:
        None when the approach has no first image or depth or nothing was found again,
        else ``(q_span, details)`` as :func:`observe_change`.
    """
    a = approach_tracks
    if a.first_image is None or a.xyz is None or a.X_WC is None or a.num_features == 0:
        return None
    q0 = _full_configuration(model, q)
    n = a.num_features
    t0, t1 = float(a.t[0]), float(push_tracks.t[-1])
    if not t1 > t0:
        return None
    blank = lambda first, fill: np.stack([first, np.full_like(first, fill)], axis=1)  # noqa: E731
    span = FeatureTracks(
        ids=a.ids,
        uv=blank(a.uv[:, 0], np.nan),
        valid=np.column_stack([a.valid[:, 0], np.zeros(n, dtype=bool)]),
        colors=blank(a.colors[:, 0], 0),
        t=np.array([t0, t1]),
        K=a.K,
        image_size=a.image_size,
        xyz=blank(a.xyz[:, 0], np.nan),
        first_image=a.first_image,
        X_WC=a.X_WC,
    )
    X_WC = np.asarray(a.X_WC, dtype=float)
    p0 = span.xyz[:, 0] @ X_WC[:3, :3].T + X_WC[:3, 3]
    p0[~span.valid[:, 0]] = np.nan
    labels, names = label_features(
        model, q0, p0, inflate=config.box_inflate_m, min_half=config.box_min_half_m
    )
    # The features each link shows in the first frame.
    shown = {n: int(np.count_nonzero(labels == k)) for k, n in enumerate(names)}
    best, q_pred, searched = None, dict(q_after), set()
    for _ in range(config.find_again_rounds):
        again = _find_in_view(model, q0, q_pred, span, labels, names, view, config)
        count = 0 if again is None else sum(again[1].values())
        if best is not None and count <= best[2]:
            break
        if again is None:
            return None
        # Every link is seen at both ends here: each joint is read from its own link's
        # features (the serial refit is for a link the arm hides; over the recorded
        # planar-chain pushes it made the span's error 0.23 deg on average, 0.15 without),
        # and, with the drift gone, a hinge a few mm off shows: a link's turn is its
        # features' rigid rotation where that fits them better (``rigid_turns``).
        q_span, details, _ = observe_change(
            model,
            q0,
            again[0],
            replace(config, depth_jump_m=0.0, serial_refit=False, rigid_turns="always"),
            pushed=pushed,
        )
        best = (q_span, details, count, again[1])
        # A link the windows did not see was predicted where it was: what was found of it
        # (near its joint) now predicts the rest better, and a joint still not observed is
        # searched for by the features its link's predictions find.
        q_pred = {**q_pred, **{n: q_span[n] for n, d in details.items() if d.get("observed")}}
        for name in _topological_joints(model):
            child = model.joints[name].child
            seen = again[1].get(child, 0)
            if name in searched or seen >= config.find_again_share * shown.get(child, 0):
                continue
            searched.add(name)
            value = _search_joint(
                model, q0, q_pred, name, span, labels, names, view, config, at_least=seen
            )
            if value is not None:
                q_pred[name] = value
    q_span, details, _, found = best
    for name in [*model.floating_bodies, *model.joints]:
        body = name if name in model.floating_bodies else model.joints[name].child
        if name in details:
            details[name]["found_again"] = int(found.get(body, 0))
    return q_span, details


def _find_in_view(model, q0, q_pred, span, labels, names, view, config, only=None):
    """:func:`_found_again` for the two-frame tracks of an interaction's span."""
    return _found_again(
        model,
        q0,
        q_pred,
        span,
        labels,
        names,
        view,
        gate_m=config.find_again_gate_m,
        only=only,
    )


def _search_joint(model, q0, q_pred, name, span, labels, names, view, config, *, at_least=0):
    """The value of joint ``name`` near ``q_pred``'s at which the most of its link's
    features are found again in ``view``: None where no value finds ``min_features`` and
    more than ``at_least``.

    Tried every 1.5 deg over +-25 deg (revolute) or every 5 mm over +-8 cm (prismatic),
    the nearest first: one push moves a joint by up to some 20 degrees or centimetres.
    """
    info = model.joints[name]
    step, reach = (math.radians(1.5), math.radians(25.0))
    if info.type == "prismatic":
        step, reach = 0.005, 0.08
    deltas = sorted(np.arange(-reach, reach + 1e-9, step), key=lambda x: (abs(x), x))
    best_count, best_value = max(config.min_features - 1, int(at_least)), None
    for delta in deltas:
        trial = {**q_pred, name: float(q_pred[name]) + float(delta)}
        again = _find_in_view(
            model, q0, trial, span, labels, names, view, config, only=(info.child,)
        )
        count = 0 if again is None else again[1].get(info.child, 0)
        if count > best_count:
            best_count, best_value = count, trial[name]
    return best_value


def pushed_body(model, link: int) -> str | None:
    """The model body a push command's ``link`` id names, or None.

    The discovered model's links are named ``body_<id>`` after the perceived body ids that
    push commands carry; a model whose links are named otherwise has none.
    """
    named = [b for b in model.bodies_with_candidates if model.body_id(b) >= 0]
    return next((b for b in named if model.body_id(b) == int(link)), None)
