"""Model-predictive pushing of a discovered object to a target joint configuration.

Given the *discovered* model of an object (a finalized ``MultibodyPlant``, e.g. loaded from
the SDFormat that :mod:`perception.object_model` writes; never the ground truth), the current
estimate of its joint configuration and a target for named joints (see
:mod:`planning.targets`), :func:`plan_push` chooses the next push and :func:`manipulate`
closes the loop: plan -> execute -> re-perceive -> update -> re-plan, until every target
joint is within tolerance or the push budget is spent.

How one push is chosen (all in the world frame ``W``, metres and radians):

1. **Which joint.** Of the target joints not yet within tolerance, the one with the largest
   error in units of its tolerance (2 degrees / 5 mm by default). Several joints are served
   one push at a time; the motion a push drags the other joints along is not aimed for,
   only bounded: a push is shortened so that every other joint stays within its observed
   range plus margin under the drag seen so far (``TargetMpcConfig.drag_guard``,
   :func:`drag_limit`), the push's own motion bounded by the pushes seen on its side
   (:func:`longest_guarded_push`), and when that leaves no push the next joint is served.
2. **Where and which way.** Candidate contact points are sampled on the faces of the
   oriented bounding boxes of the collision geometry of the joint's child link, a
   fingertip radius away from the face edges (or on given link points, with side normals
   from the principal axes of their footprint on the table). At the current
   configuration the model's ``CalcJacobianTranslationalVelocity`` gives each point's
   velocity ``v = dp/dq`` per unit joint velocity (the joint's column), signed so that it
   moves the joint toward the target. The push direction is ``v``'s unit direction, projected
   into the table plane when the horizontal part keeps at least ``plane_keep_fraction`` of
   its length (objects on the table are best pushed sideways), otherwise the full 3-D
   direction. A candidate is kept only if the fingertip can make that push *from outside the
   link*: the face normal opposes the direction (``-n . u >= face_alignment``), the contact
   is above the table, the fingertip path (pre-push point to the end of the longest push) is
   within the arm's horizontal reach and not inside any link's box. Pulling (a fingertip
   behind a hook or handle) is never planned: a discovered model has no notion of a handle,
   so only pushes are used; a joint that can only be moved by pulling is reported
   "infeasible". Of the kept candidates the one with the largest gain
   ``g = |dp/dq|`` along the push direction (the most joint motion per metre of push: far
   from a revolute axis, along a prismatic axis) wins.
3. **How far: the MPC.** A cvxpy QP over a horizon of ``H`` pushes with decision variables
   the push distances ``0 <= d_k <= max_push_distance`` (the arm's reach per push) and the
   linearized joint motion ``q_{k+1} = q_k + s * eta * d_k / g`` (``s`` the sign toward the
   target, ``eta`` the push efficiency estimated online). Cost: stage and terminal squared
   errors to the target in units of the tolerance, plus push effort ``(d_k / d_max)^2``.
   Constraint: the joint stays within its observed range widened by ``range_margin`` even
   under a pessimistic efficiency ``eta * (1 + u / sqrt(n + 1))`` (``n`` pushes observed so
   far), so an unknown efficiency never drives the joint out of range; by default the same
   pessimistic prediction may not pass the target by more than the tolerance either (pushes
   cannot pull back, e.g. a drawer pushed too far in). The first push is
   applied (receding horizon). The force cap is not in the QP (the model has no friction
   or stiffness to predict a force from): every command carries ``max_force`` for the
   controller, and a joint that does not move under it is found by the stall test below.
4. **Efficiency.** After each push the observed joint motion over the motion predicted with
   ``eta = 1`` is one observation of ``eta``; :func:`update_after_push` keeps a recursive
   mean with a floor on the gain (it follows a slowly changing efficiency, e.g. the
   sub-linear rotation of a door pushed along a straight line). A push that moved the joint
   less than ``stall_fraction`` of the prediction is a stall, and what else the push did
   says why: when the pushed tool moved (a floating body of the model) the push
   engaged and that side of the joint is inefficient (its efficiency is updated and the
   next push tries the joint's other side); when nothing moved the fingertip most likely
   stopped short of the real surface (a model box a few millimetres off a thin blade's
   edge), so the push's travel past the modelled surface is known to be free and the next
   push on that side adds it (``slack``, up to ``max_slack``; the efficiency is not
   updated, and the range constraint counts only the push beyond it; a push too short to
   show free travel deepens that side's next push by ``min_push_distance``); when the
   joint was not re-perceived nothing is learned but how far the push may have moved it
   unseen (``MpcState.unseen``: up to its pessimistic motion), and once ``unseen_after``
   pushes in a row went so, the range and overshoot constraints of later pushes hold for
   all of that. ``max_stalls`` stalls in a row make the joint "infeasible" (blocked, or
   the force cap is too low).

A configuration estimate maps joint names to values and, for a model whose base link floats
(a tool lying free on the table), may also give that body's pose ``X_WB`` (4x4), so that
the contact points follow the object as it slides.

Plan statuses: "moving" (a command is given), "reached" (all target joints within
``aim_fraction`` of their tolerance, or within it when no push can be made), "infeasible"
(with why: no reachable contact, stalled, range), "budget spent".

:func:`reactive_push` is the baseline without model prediction: the same contact choice, a
push distance proportional to the joint error with a fixed gain, no range prediction.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import cvxpy as cp
import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import BodyIndex, JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from perception.evidence import KinematicModel, PushCommand
from perception.object_model import ObjectModelConfig, joint_name, link_name, object_model_sdf
from planning.targets import format_target, parse_target

__all__ = [
    "ContactChoice",
    "JointInfo",
    "ManipulationResult",
    "MpcState",
    "PushPlan",
    "PushRecord",
    "TargetModel",
    "TargetMpcConfig",
    "check_target",
    "manipulate",
    "plan_push",
    "reactive_plan",
    "reactive_push",
    "drag_limit",
    "longest_guarded_push",
    "first_touch",
    "select_contact",
    "solve_push_distances",
    "target_model_from_kinematic_model",
    "update_after_push",
]

STATUSES = ("moving", "reached", "infeasible", "budget spent")


# How the object-model writer names a perceived body's link.
_PERCEIVED_BODY = re.compile(r"body_(\d+)")


@dataclass(frozen=True, kw_only=True)
class TargetMpcConfig:
    """Parameters of the target-configuration MPC.

    Fields:
        horizon: number of pushes ``H`` the QP looks ahead.
        max_push_distance: the longest push, m (the arm's reach per interaction).
        min_push_distance: the shortest push worth making, m (the push controller stops
            within 5 mm of its goal).
        max_force: the contact-force cap put on every command, N.
        range_margin_rad, range_margin_m: how far beyond the observed joint range a push may
            drive a revolute (rad) or prismatic (m) joint, even in the pessimistic case.
        tolerance_deg, tolerance_mm: a joint is at its target within this error.
        stage_weight, terminal_weight: weights of the squared errors (in tolerances) after
            the intermediate pushes and after the last push of the horizon.
        effort_weight: weight of ``(d_k / max_push_distance)^2``.
        initial_efficiency: the prior push efficiency (observed over predicted motion).
        efficiency_bounds: one efficiency observation is clipped to this interval.
        efficiency_uncertainty: relative uncertainty ``u`` of the efficiency before any
            observation; after ``n`` observations ``u / sqrt(n + 1)`` (the range constraint
            uses the pessimistic efficiency ``eta * (1 + u / sqrt(n + 1))``). The default 1
            makes the first push's pessimistic efficiency 2, the upper efficiency bound: in
            the station a drawer's first push moved it 1.7 times the planned distance, and a
            drawer closed too far cannot be pulled back.
        efficiency_min_gain: the floor on the recursive-mean gain (forgetting).
        stall_fraction: a push moving the joint less than this share of the prediction
            (with ``eta = 1``) is a stall.
        max_stalls: this many stalls in a row make the joint infeasible.
        unseen_after: once this many pushes in a row on a joint were not re-perceived,
            what they may have moved it (``MpcState.unseen``) bounds the next pushes. One
            alone is most often a push that hardly moved its link (scissors, tasks seed 6:
            4 features left on the pushed blade, the joint 0.00 deg; bounding by its
            pessimistic motion left no push at all).
        aim_fraction: the loop pushes on while a joint's estimated error exceeds this
            share of its tolerance, and a joint within the tolerance but not this close
            counts as reached only when no push can be made (budget spent, one stall
            within the middle of aim and tolerance, max_stalls beyond it, no contact, the
            range, a shortest push that could pass the target by more than the tolerance):
            re-perceiving the last push errs by 0.2-0.5 deg, and a door the estimate
            stopped at 1.99 deg was 2.16 deg off (benchmarks/tasks.py office_door seed 9).
            1 stops at the tolerance's edge.
        max_slack: the most a side's pushes are extended by the travel that stalls with
            nothing moving showed free (``MpcState.slack``), m.
        same_face_m, same_face_deg: a contact within this distance (m, body frame) of the
            contact a side's face was learned at, on a face whose normal is within this
            angle (deg), is the same face: it shares that face's efficiency, free travel
            and responses (``MpcState.faces``). Another face of the same side starts
            afresh: scissors (tasks seed 5) pushed on one arm of the free blade learned
            19.5 mm of free travel and an efficiency of 0.34 there; both taken to the
            blade's other arm, pushed the other way, made a 50 mm push that turned the
            joint 15.9 deg for the 11.4 wanted.
        new_face_borrows_observations: if True a face not pushed yet whose efficiency
            is another face's higher estimate gets that face's pessimistic factor, not a
            first push's: the range check then doubled an efficiency that was already the
            side's highest. The office door at tasks seed 2 (37bbe71): its first push,
            5.7 mm on one face, turned the leaf 4.09 deg for the 1.93 planned (2.0, the
            upper bound, learned); the leaf's other face then took 2.0 times the first
            push's factor 2, a 5 mm push's pessimistic motion was 6.8 deg for 6.1 deg left
            below the range's end plus margin, and the joint was given up 2.2 deg off.
            Off by default until the tasks' ten seeds are run with it.
        still_m, still_deg: in a stall, a floating body that moved less than this (m; deg
            of rotation) counts as still (with all of them still, the push did not
            engage).
        sample_spacing: spacing of the contact candidates on the link faces, m.
        plane_keep_fraction: the push direction is projected into the table plane when the
            horizontal part keeps at least this share of the point velocity.
        face_alignment: a candidate needs ``-n . u`` at least this (cosine; 0.5 = 60 deg).
        min_gain: candidates moving less than this per unit joint velocity are refused (m
            per rad: too near a revolute axis; m per m: pushing across a prismatic axis).
        table_height: z of the table top in the world, m.
        min_contact_height: lowest fingertip-centre height of a contact, m (a contact point
            lower than this is touched by the sphere's lower half at this height).
        max_contact_height: highest contact above the table, m.
        preferred_contact_height: of equally good contacts, the one nearest this height
            above the table is taken, m.
        min_point_height: contact points lower than this above the table are refused, m.
        fingertip_radius: radius of the pusher fingertip sphere, m.
        pre_push_offset: gap between the fingertip and the contact at the pre-push pose, m.
        arm_position_W: the arm base in the world, m; reach is measured horizontally from it.
        min_reach, max_reach: allowed horizontal distance of the fingertip path from the
            arm base, m (inside the push controller's 0.25-0.9 m).
        reactive_gain_m_per_rad, reactive_gain_m_per_m: the baseline's push distance per
            unit joint error (revolute, prismatic).
        overshoot_guard: if True the pessimistic prediction must also stay within the
            tolerance past the target (pushing only: an overshoot may be impossible to undo).
        parent_push_mass_ratio: a joint whose parent is a floating body (an object lying
            free on the table, e.g. a drawer perceived as the free body and its cabinet as
            the child) is moved by pushing the parent, the other way, when the parent's
            model mass is below this share of the mass of the child and its descendants:
            a push on the heavier side drags the lighter one along through the joint's
            friction instead of moving the joint. 0 always pushes the child. After a
            stall the planner tries the other side, where there is one (a floating
            parent with contact candidates), and keeps to it while it moves the joint
            (``MpcState.other_side``): a pair of scissors pushed on one blade turned on
            the table as a whole, its pivot carried along, and the joint did not move.
        obstacle_margin, obstacle_min_height: a candidate whose pre-push fingertip
            centre has two or more of the model's static points (``TargetModel.
            obstacle_points_W``, those higher than ``obstacle_min_height`` above the
            table) within the fingertip radius plus ``obstacle_margin`` is refused: the
            cupboard's door pushed closed from its edge had its pre-push pose in the
            corner of the picture cube beside it, and every descent landed on the cube
            (tasks seed 0 with the park), m.
        path_look_ahead, path_margin, path_tool_height, path_tolerance, path_min_points:
            with the scene's points (``scene_points_W`` of :func:`select_contact`, e.g.
            the depth points), a candidate is refused when its fingertip would meet
            something before the contact: ``path_min_points`` or more points more than
            ``path_tolerance`` in front of the contact, within ``path_look_ahead`` of it
            along the push, and either within the fingertip radius plus ``path_margin``
            of its line or above it in the band the rod sweeps (up to
            ``path_tool_height`` above the fingertip centre, as wide as the sphere plus
            the margin). A clear path is preferred to one :func:`first_touch` must
            correct: the depth points are thinned to one per centimetre voxel, which
            makes a thin part's extent up to 5 mm short and its points few, and
            first_touch, which needs three within 18 mm of the line, missed the end of a
            drawer's bar handle 5 mm beside the line (drawers seed 5: the drawer closed
            66 mm for a 20 mm push). Drawers seed 2 with the park (session 18): a contact
            under the bar handle had the rod meet the bar 36 mm early, the drawer closed
            twice the planned 26 mm and the retract, rising under the bar, dragged it
            43 mm open again; two contacts above the bar, grazing its top (15.5 mm from
            the push line), had the push counted from the bar and end short of the face.
            When every candidate is refused so, the test is dropped; ``path_look_ahead``
            0 turns it off, m.
        path_skip_pushed_face: if True the path test leaves out the points within
            ``path_tolerance`` of the pushed face's plane (through the contact, with the
            face's normal): pushed obliquely, the fingertip's path (a cylinder about the
            line through the contact) crosses the pushed face itself, whose depth points
            then count as an obstacle. The stapler at tasks seed 3 (37bbe71): with its
            arm's outer face, 24 deg oblique to the push, refused, the only contact left
            was the arm's end face by the hinge (gain 47 mm), three pushes there stalled
            and the joint was given up 16.7 deg short; with this the third push went to
            the outer face and the task ended 0.02 deg off in 6 pushes
            (benchmarks/results/tasks.md, session 21). Off by default until the tasks'
            ten seeds are run with it.
        drag_guard: if True a push is also shortened so that the joints it may drag along
            (the other joints of the model) stay within their observed range plus margin
            (see :func:`drag_limit`): on the planar chain task a push on one joint moved the
            other back by about half of its own motion, and one push so drove the other
            joint 4.06 deg beyond its range plus margin (benchmarks/results/tasks.md,
            session 11).
        drag_prior: until a push on a joint (from a side) has moved it by its tolerance,
            the drag of a joint in series with it (an ancestor or a descendant in the
            kinematic tree) is taken to lie within ``+-drag_prior`` times the pushed
            joint's motion (the chain measured -0.31 to -0.86 per push, the larger ones
            from short pushes: session 15). Joints in other branches (the two slides of a
            set of drawers) and joints of the other type (metres per radian have no prior
            scale: an office door's model with a spurious 14 mm slide in series was
            stopped by it) are not dragged until seen to be. The motion the drag allows
            bounds a side's first push's nominal motion (its pessimistic motion, twice
            that, leaves no push at the top of the chain's ranges) and, from its first
            re-perceived push on, the motion the responses seen allow
            (:func:`longest_guarded_push`). Analytic chain with drags -0.5 and -0.6,
            both joints at the top of their observed range as after the chain task's
            discovery: 0.5 reaches the middle in 10 pushes within the range, 0 in 9 but
            drags a joint 0.65 deg past its range plus margin.
        drag_safety: after observations, the drag interval is the observed ratios' hull
            (with 0) widened by this factor (on the chain, a side's later ratios stayed
            within 1.25 times the hull of its earlier ones: session 15).
        solver: the cvxpy solver name.
    """

    horizon: int = 5
    max_push_distance: float = 0.05
    min_push_distance: float = 0.005
    max_force: float = 15.0
    range_margin_rad: float = math.radians(2.0)
    range_margin_m: float = 0.005
    tolerance_deg: float = 2.0
    tolerance_mm: float = 5.0
    stage_weight: float = 1.0
    terminal_weight: float = 10.0
    effort_weight: float = 0.01
    initial_efficiency: float = 1.0
    efficiency_bounds: tuple[float, float] = (0.05, 2.0)
    efficiency_uncertainty: float = 1.0
    efficiency_min_gain: float = 0.3
    stall_fraction: float = 0.15
    max_stalls: int = 3
    unseen_after: int = 2
    aim_fraction: float = 0.5
    max_slack: float = 0.02
    same_face_m: float = 0.05
    same_face_deg: float = 30.0
    new_face_borrows_observations: bool = False
    still_m: float = 0.003
    still_deg: float = 1.0
    sample_spacing: float = 0.01
    plane_keep_fraction: float = 0.7
    face_alignment: float = 0.5
    min_gain: float = 0.03
    table_height: float = 0.0
    min_contact_height: float = 0.0155
    max_contact_height: float = 0.6
    preferred_contact_height: float = 0.03
    min_point_height: float = 0.002
    fingertip_radius: float = 0.015
    pre_push_offset: float = 0.03
    arm_position_W: tuple[float, float, float] = (0.0, 0.0, 0.0)
    min_reach: float = 0.3
    max_reach: float = 0.85
    reactive_gain_m_per_rad: float = 0.15
    reactive_gain_m_per_m: float = 0.8
    overshoot_guard: bool = True
    parent_push_mass_ratio: float = 0.5
    obstacle_margin: float = 0.005
    obstacle_min_height: float = 0.01
    path_look_ahead: float = 0.06
    path_margin: float = 0.006
    path_tool_height: float = 0.06
    path_tolerance: float = 0.005
    path_min_points: int = 2
    path_skip_pushed_face: bool = False
    drag_guard: bool = True
    drag_prior: float = 0.8
    drag_safety: float = 1.25
    solver: str = "CLARABEL"

    def __post_init__(self):
        if int(self.horizon) < 1 or int(self.horizon) != self.horizon:
            raise ValueError(f"horizon: expected an integer >= 1, got {self.horizon}")
        if int(self.max_stalls) < 1 or int(self.max_stalls) != self.max_stalls:
            raise ValueError(f"max_stalls: expected an integer >= 1, got {self.max_stalls}")
        if int(self.path_min_points) < 1 or int(self.path_min_points) != self.path_min_points:
            raise ValueError(
                f"path_min_points: expected an integer >= 1, got {self.path_min_points}"
            )
        if int(self.unseen_after) < 1 or int(self.unseen_after) != self.unseen_after:
            raise ValueError(f"unseen_after: expected an integer >= 1, got {self.unseen_after}")
        positive = (
            "max_push_distance",
            "min_push_distance",
            "max_force",
            "tolerance_deg",
            "tolerance_mm",
            "terminal_weight",
            "initial_efficiency",
            "efficiency_min_gain",
            "sample_spacing",
            "min_gain",
            "fingertip_radius",
            "max_reach",
            "reactive_gain_m_per_rad",
            "reactive_gain_m_per_m",
        )
        for name in positive:
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: expected a finite positive value, got {v}")
        non_negative = (
            "range_margin_rad",
            "range_margin_m",
            "stage_weight",
            "effort_weight",
            "efficiency_uncertainty",
            "stall_fraction",
            "max_slack",
            "same_face_m",
            "still_m",
            "still_deg",
            "pre_push_offset",
            "min_reach",
            "min_contact_height",
            "min_point_height",
            "preferred_contact_height",
            "parent_push_mass_ratio",
            "drag_prior",
            "obstacle_margin",
            "obstacle_min_height",
            "path_look_ahead",
            "path_margin",
            "path_tool_height",
            "path_tolerance",
        )
        for name in non_negative:
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name}: expected a finite value >= 0, got {v}")
        if self.max_slack > self.max_push_distance - self.min_push_distance:
            raise ValueError(
                f"max_slack: expected <= max_push_distance - min_push_distance "
                f"({self.max_push_distance - self.min_push_distance:g}), got {self.max_slack}"
            )
        if self.min_push_distance > self.max_push_distance:
            raise ValueError(
                f"min_push_distance: expected <= max_push_distance ({self.max_push_distance}), "
                f"got {self.min_push_distance}"
            )
        lo, hi = (float(v) for v in self.efficiency_bounds)
        if not (0 < lo < hi and math.isfinite(hi)):
            raise ValueError(
                f"efficiency_bounds: expected 0 < low < high, got {self.efficiency_bounds}"
            )
        if not 0 < self.efficiency_min_gain <= 1:
            raise ValueError(
                f"efficiency_min_gain: expected a value in (0, 1], got {self.efficiency_min_gain}"
            )
        if not (math.isfinite(self.drag_safety) and self.drag_safety >= 1):
            raise ValueError(f"drag_safety: expected a finite factor >= 1, got {self.drag_safety}")
        if not 0 <= self.same_face_deg <= 180:
            raise ValueError(
                f"same_face_deg: expected an angle in [0, 180], got {self.same_face_deg}"
            )
        if not 0 < self.aim_fraction <= 1:
            raise ValueError(f"aim_fraction: expected a share in (0, 1], got {self.aim_fraction}")
        for name in ("plane_keep_fraction", "face_alignment"):
            v = float(getattr(self, name))
            if not 0 <= v <= 1:
                raise ValueError(f"{name}: expected a value in [0, 1], got {v}")
        if self.min_reach >= self.max_reach:
            raise ValueError(
                f"min_reach: expected less than max_reach ({self.max_reach}), got {self.min_reach}"
            )
        if self.min_contact_height > self.max_contact_height:
            raise ValueError(
                f"min_contact_height: expected <= max_contact_height ({self.max_contact_height}),"
                f" got {self.min_contact_height}"
            )
        arm = np.asarray(self.arm_position_W, dtype=float)
        if arm.shape != (3,) or not np.all(np.isfinite(arm)):
            raise ValueError(f"arm_position_W: expected a finite 3-vector, got {arm}")
        if self.solver not in cp.installed_solvers():
            raise ValueError(
                f"solver: {self.solver!r} is not installed; expected one of "
                f"{cp.installed_solvers()}"
            )

    def tolerance(self, joint_type: str) -> float:
        """The target tolerance of a joint type, rad or m."""
        return (
            math.radians(self.tolerance_deg)
            if joint_type == "revolute"
            else self.tolerance_mm / 1000.0
        )

    def margin(self, joint_type: str) -> float:
        """The range margin of a joint type, rad or m."""
        return self.range_margin_rad if joint_type == "revolute" else self.range_margin_m


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class JointInfo:
    """One single-degree-of-freedom joint of the model.

    Fields:
        name: the joint's name in the plant.
        type: "revolute" or "prismatic".
        lower, upper: the observed range of the joint coordinate, rad or m (may be infinite).
        child: the name of the joint's child body (the link the pushes act on).
        parent: the name of the joint's parent body ("" when not given).
    """

    name: str
    type: str
    lower: float
    upper: float
    child: str
    parent: str = ""


def _box_face_samples(
    half: np.ndarray, spacing: float, edge_margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points on the six faces of a box centred at the origin, outward normals, and each
    point's edge score: the sum over the face's two directions of the distance to the
    face's edges, each capped at twice ``edge_margin`` (larger: safer from slipping off).

    Points lie on a grid of about ``spacing`` that keeps ``edge_margin`` from the face's
    edges (a fingertip touching nearer to an edge than its radius slips off); across a
    face narrower than twice the margin, on its centre line.
    """
    points, normals, edges = [], [], []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        grids = []
        for a in others:
            usable = max(float(half[a]) - edge_margin, 0.0)
            n = max(2, int(round(2 * usable / spacing)) + 1) if usable > 0 else 1
            grids.append(np.linspace(-usable, usable, n) if n > 1 else np.zeros(1))
        u, v = np.meshgrid(grids[0], grids[1], indexing="ij")
        cap = 2 * edge_margin
        edge = (
            np.minimum(half[others[0]] - np.abs(u), cap)
            + np.minimum(half[others[1]] - np.abs(v), cap)
        ).ravel()
        for sign in (-1.0, 1.0):
            p = np.zeros((u.size, 3))
            p[:, others[0]] = u.ravel()
            p[:, others[1]] = v.ravel()
            p[:, axis] = sign * half[axis]
            nrm = np.zeros_like(p)
            nrm[:, axis] = sign
            points.append(p)
            normals.append(nrm)
            edges.append(edge)
    return np.concatenate(points), np.concatenate(normals), np.concatenate(edges)


def _check_link_points(name: str, value, R_WB: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Given link points (N, 3) in the body frame, returns them with outward side normals.

    The normals lie in the table plane: in the principal axes of the points' footprint
    (seen in the world orientation ``R_WB`` of the body), the gradient of the ellipse
    through the footprint's extents, ``(x / a^2, y / b^2)``: the long sides of a slender link
    get the normals across it, its ends the normals along it.
    """
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"link_points[{name!r}]: cannot convert to floats: {e}") from e
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3 or not np.all(np.isfinite(p)):
        raise ValueError(
            f"link_points[{name!r}]: expected finite (N, 3) points, N >= 3, got {p.shape}"
        )
    xy = (p @ R_WB.T)[:, :2]
    centre = xy.mean(axis=0)
    _, _, axes = np.linalg.svd(xy - centre, full_matrices=False)
    local = (xy - centre) @ axes.T
    extent = np.maximum(np.abs(local).max(axis=0), 1e-6)
    grad = local / extent**2
    norm = np.linalg.norm(grad, axis=1, keepdims=True)
    n_xy = np.where(norm > 1e-12, grad / np.maximum(norm, 1e-12), 0.0) @ axes
    n_W = np.concatenate([n_xy, np.zeros((len(p), 1))], axis=1)
    return p, n_W @ R_WB


class TargetModel:
    """A discovered object's kinematic model, ready for planning pushes.

    Holds the finalized plant (only read), its own context, the movable joints with their
    observed ranges and, per link, contact candidates (points and outward normals in the
    link frame) and oriented boxes (for the fingertip-clearance check).

    Args:
        plant: a finalized ``MultibodyPlant`` holding the discovered model (its world frame
            ``P`` is placed in the real world by ``X_WP``).
        scene_graph: the ``SceneGraph`` the plant registered its geometry with; the link
            candidates are sampled on the oriented bounding boxes of each body's collision
            geometry. Optional when ``link_points`` covers the links.
        joint_ranges: joint name -> observed (lower, upper), rad or m. Joints not given use
            the plant's position limits (for a model from :mod:`perception.object_model`,
            those are the observed range plus its margin).
        link_points: body name -> (N, 3) points on the link in its body frame, m; used
            instead of the geometry for those bodies (side normals in the table plane, from
            the footprint's principal axes at the default configuration).
        X_WP: pose of the plant's world frame in the real world (4x4 or RigidTransform);
            identity by default.
        sample_spacing: spacing of the candidates on the box faces, m.
        edge_margin: candidates keep this distance from the edges of their face where the
            face is wide enough (a fingertip of this radius slips off an edge), m.
        clearance_exclude: bodies whose boxes the fingertip-clearance check ignores (e.g.
            a discovered model's static background: the bounding box of every static
            feature, the table top included, would hold every pre-push point).
        obstacle_points_W: (N, 3) points of what stands still (a discovered model's static
            features), in the real world, m: a pre-push pose among them is refused (see
            :func:`select_contact`); None: none.

    Raises:
        ValueError: a plant that is not finalized, no revolute or prismatic joint, two
            joints with the same name, bad ranges or points, or ``X_WP`` not a transform.
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        *,
        scene_graph=None,
        joint_ranges: Mapping[str, tuple[float, float]] | None = None,
        link_points: Mapping[str, np.ndarray] | None = None,
        X_WP=None,
        sample_spacing: float = 0.01,
        edge_margin: float = 0.015,
        clearance_exclude=(),
        obstacle_points_W=None,
    ):
        if not isinstance(plant, MultibodyPlant) or not plant.is_finalized():
            raise ValueError("plant: expected a finalized MultibodyPlant")
        if not (math.isfinite(sample_spacing) and sample_spacing > 0):
            raise ValueError(f"sample_spacing: expected a positive value, got {sample_spacing}")
        if not (math.isfinite(edge_margin) and edge_margin >= 0):
            raise ValueError(f"edge_margin: expected a value >= 0 in m, got {edge_margin}")
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        if X_WP is None:
            X_WP = RigidTransform()
        if not isinstance(X_WP, RigidTransform):
            X = np.asarray(X_WP, dtype=float)
            if X.shape != (4, 4) or not np.all(np.isfinite(X)):
                raise ValueError(f"X_WP: expected a (4, 4) transform, got shape {X.shape}")
            try:
                X_WP = RigidTransform(X)
            except Exception as e:  # noqa: BLE001 - pydrake raises RuntimeError
                raise ValueError(f"X_WP: not a rigid transform: {e}") from e
        self._X_WP = X_WP
        if isinstance(clearance_exclude, str):
            raise ValueError(
                f"clearance_exclude: expected a collection of body names, got {clearance_exclude!r}"
            )
        self._clearance_exclude = frozenset(str(b) for b in clearance_exclude)
        obstacles = np.zeros((0, 3)) if obstacle_points_W is None else obstacle_points_W
        obstacles = np.array(obstacles, dtype=float)  # a copy: it is made read-only below
        if obstacles.size == 0:
            obstacles = np.zeros((0, 3))
        if obstacles.ndim != 2 or obstacles.shape[1] != 3 or not np.all(np.isfinite(obstacles)):
            raise ValueError(
                f"obstacle_points_W: expected finite (N, 3) points, got shape {obstacles.shape}"
            )
        self._obstacles = obstacles
        self._obstacles.setflags(write=False)
        joint_ranges = dict(joint_ranges or {})
        self._joints: dict[str, JointInfo] = {}
        self._joint_objects = {}
        for index in plant.GetJointIndices():
            joint = plant.get_joint(index)
            kind = joint.type_name()
            if kind not in ("revolute", "prismatic"):
                continue
            name = joint.name()
            if name in self._joints:
                raise ValueError(f"plant: two joints are named {name!r}; names must be unique")
            if name in joint_ranges:
                try:
                    lo, hi = (float(v) for v in joint_ranges[name])
                except (TypeError, ValueError) as e:
                    raise ValueError(
                        f"joint_ranges[{name!r}]: expected (lower, upper), got "
                        f"{joint_ranges[name]!r}"
                    ) from e
            else:
                lo = float(joint.position_lower_limits()[0])
                hi = float(joint.position_upper_limits()[0])
            if math.isnan(lo) or math.isnan(hi) or lo > hi:
                raise ValueError(f"joint_ranges[{name!r}]: expected lower <= upper, got {lo, hi}")
            self._joints[name] = JointInfo(
                name, kind, lo, hi, joint.child_body().name(), joint.parent_body().name()
            )
            self._joint_objects[name] = joint
        unknown = sorted(set(joint_ranges) - set(self._joints))
        if unknown:
            raise ValueError(
                f"joint_ranges: the model has no joints {unknown}; its joints are "
                f"{list(self._joints)}"
            )
        if not self._joints:
            raise ValueError("plant: the model has no revolute or prismatic joint to move")
        self._floating = {}
        for index in range(plant.num_bodies()):
            body = plant.get_body(BodyIndex(index))
            if body.is_floating_base_body():
                self._floating[body.name()] = body
        link_points = dict(link_points or {})
        inspector = None if scene_graph is None else scene_graph.model_inspector()
        self._candidates: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._edges: dict[str, np.ndarray] = {}
        self._boxes: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
        for index in range(plant.num_bodies()):
            body = plant.get_body(BodyIndex(index))
            name = body.name()
            points, normals, edges, boxes = [], [], [], []
            if inspector is not None:
                for gid in plant.GetCollisionGeometriesForBody(body):
                    obb = inspector.GetObbInGeometryFrame(gid)
                    if obb is None:
                        continue
                    X_BO = inspector.GetPoseInFrame(gid) @ obb.pose()
                    half = np.asarray(obb.half_width(), dtype=float)
                    R, p0 = X_BO.rotation().matrix(), X_BO.translation()
                    boxes.append((R, p0, half))
                    if name not in link_points:
                        p, n, e = _box_face_samples(half, sample_spacing, edge_margin)
                        points.append(p @ R.T + p0)
                        normals.append(n @ R.T)
                        edges.append(e)
            if name in link_points:
                X_PB = plant.EvalBodyPoseInWorld(self._context, body)
                R_WB = (X_WP @ X_PB).rotation().matrix()
                p, n = _check_link_points(name, link_points.pop(name), R_WB)
                points, normals, edges = [p], [n], [np.full(len(p), np.inf)]
            self._boxes[name] = boxes
            if points:
                self._candidates[name] = (np.concatenate(points), np.concatenate(normals))
                self._edges[name] = np.concatenate(edges)
        if link_points:
            raise ValueError(
                f"link_points: the plant has no bodies {sorted(link_points)}; its bodies are "
                f"{[plant.get_body(BodyIndex(i)).name() for i in range(plant.num_bodies())]}"
            )

    def __copy__(self) -> TargetModel:
        return self

    def __deepcopy__(self, memo) -> TargetModel:
        # Logically immutable (its context is scratch space for the Jacobians), so copies
        # share it: Drake copies abstract port values, and a plant cannot be pickled.
        return self

    @property
    def plant(self) -> MultibodyPlant:
        """The model's plant (read only)."""
        return self._plant

    @property
    def X_WP(self) -> RigidTransform:
        """Pose of the plant's world frame in the real world."""
        return self._X_WP

    @property
    def joints(self) -> dict[str, JointInfo]:
        """Joint name -> :class:`JointInfo` of every revolute and prismatic joint."""
        return dict(self._joints)

    def joint_types(self) -> dict[str, str]:
        """Joint name -> "revolute" or "prismatic"."""
        return {name: j.type for name, j in self._joints.items()}

    def candidates(self, body_name: str) -> tuple[np.ndarray, np.ndarray]:
        """The contact candidates of a body: points and outward normals, body frame.

        Raises:
            ValueError: a body without candidates (the message lists those with).
        """
        if body_name not in self._candidates:
            raise ValueError(
                f"body_name: no contact candidates on {body_name!r}; bodies with candidates: "
                f"{sorted(self._candidates)}"
            )
        return self._candidates[body_name]

    @property
    def bodies_with_candidates(self) -> tuple[str, ...]:
        """Names of the bodies that have contact candidates."""
        return tuple(self._candidates)

    def edge_scores(self, body_name: str) -> np.ndarray:
        """(N,) each candidate's distance from its face's edges: the sum over the face's two
        directions of the distance to the edges, each capped at twice the edge margin, m
        (infinite for given link points)."""
        self.candidates(body_name)
        return self._edges[body_name]

    @property
    def floating_bodies(self) -> tuple[str, ...]:
        """Names of the bodies with a floating base (e.g. a tool lying free on the table):
        a configuration may give their pose ``X_WB`` (4x4, real world)."""
        return tuple(self._floating)

    def check_configuration(self, q: Mapping) -> dict:
        """Validates a configuration: joint name -> finite value (rad or m), and optionally
        floating body name -> (4, 4) pose ``X_WB`` in the real world.

        Returns:
            A copy with floats for joints and read-only arrays for poses.

        Raises:
            ValueError: not a mapping, a name that is neither a joint nor a floating body
                (the message lists both), a non-finite value or a bad pose.
        """
        if not isinstance(q, Mapping):
            raise ValueError(f"q: expected a mapping joint name -> value, got {type(q).__name__}")
        out = {}
        for name, value in q.items():
            if name in self._joints:
                try:
                    value = float(value)
                except (TypeError, ValueError) as e:
                    raise ValueError(f"q[{name!r}]: expected a number, got {value!r}") from e
                if not math.isfinite(value):
                    raise ValueError(f"q[{name!r}]: expected a finite value, got {value}")
            elif name in self._floating:
                X = np.array(value, dtype=float)
                if X.shape != (4, 4) or not np.all(np.isfinite(X)):
                    raise ValueError(f"q[{name!r}]: expected a finite (4, 4) pose X_WB")
                R = X[:3, :3]
                if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
                    raise ValueError(f"q[{name!r}]: the rotation part is not a rotation")
                X.setflags(write=False)
                value = X
            else:
                raise ValueError(
                    f"q: the model has no joint {name!r}; its joints are {list(self._joints)}"
                    + (f" and floating bodies {list(self._floating)}" if self._floating else "")
                )
            out[name] = value
        return out

    def set_configuration(self, q: Mapping) -> None:
        """Sets the model's own context to ``q`` (others unchanged).

        Args:
            q: joint name -> rad or m, and optionally floating body name -> (4, 4) pose
                ``X_WB`` in the real world (see :meth:`check_configuration`).

        Raises:
            ValueError: see :meth:`check_configuration`.
        """
        X_PW = self._X_WP.inverse()
        for name, value in self.check_configuration(q).items():
            if name in self._floating:
                X_PB = X_PW @ RigidTransform(np.asarray(value))
                self._plant.SetFreeBodyPose(self._context, self._floating[name], X_PB)
                continue
            joint = self._joint_objects[name]
            if self._joints[name].type == "revolute":
                joint.set_angle(self._context, value)
            else:
                joint.set_translation(self._context, value)

    def model_configuration(self) -> dict:
        """The configuration the model was built at (where its geometry is): every joint
        at 0, every floating body at its default pose ``X_WB`` (4x4), in the real world.
        Unlike :meth:`body_pose_W`, it does not depend on the configuration last set."""
        q = {name: 0.0 for name in self._joints}
        for name, body in self._floating.items():
            X_PB = self._plant.GetDefaultFloatingBaseBodyPose(body)
            q[name] = (self._X_WP @ X_PB).GetAsMatrix4()
        return q

    def body_pose_W(self, body_name: str) -> RigidTransform:
        """Pose of a body in the real world at the configuration last set."""
        body = self._plant.GetBodyByName(body_name)
        return self._X_WP @ self._plant.EvalBodyPoseInWorld(self._context, body)

    def point_velocities_W(self, body_name: str, p_B: np.ndarray, joint_name: str) -> np.ndarray:
        """(N, 3) velocities in the real world of body points per unit joint velocity.

        Args:
            body_name: the body the points are fixed to.
            p_B: (N, 3) points in the body frame, m.
            joint_name: the joint whose column of the Jacobian is taken.

        Returns:
            m/s per rad/s (revolute) or per m/s (prismatic), at the configuration last set.
        """
        plant = self._plant
        body = plant.GetBodyByName(body_name)
        J = plant.CalcJacobianTranslationalVelocity(
            self._context,
            JacobianWrtVariable.kV,
            body.body_frame(),
            np.asfortranarray(np.asarray(p_B, dtype=float).T),
            plant.world_frame(),
            plant.world_frame(),
        )
        col = J[:, self._joint_objects[joint_name].velocity_start()].reshape(-1, 3)
        return col @ self._X_WP.rotation().matrix().T

    @property
    def obstacle_points_W(self) -> np.ndarray:
        """(N, 3) points of what stands still, in the real world, m (read-only)."""
        return self._obstacles

    def boxes_W(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The oriented boxes the fingertip must keep out of, in the real world: (R_WO, p_WO,
        half widths) of every link but those in ``clearance_exclude``."""
        out = []
        for name, boxes in self._boxes.items():
            if name in self._clearance_exclude:
                continue
            X = self.body_pose_W(name)
            R, p = X.rotation().matrix(), X.translation()
            for R_BO, p_BO, half in boxes:
                out.append((R @ R_BO, R @ p_BO + p, half))
        return out

    def surface_points_W(self, spacing: float = 0.01) -> np.ndarray:
        """(N, 3) points about ``spacing`` apart on the faces of :meth:`boxes_W` (every
        link but the excluded ones) at the configuration last set, m: the model's idea of
        where the object is, for a fingertip's clearance where the camera cannot see."""
        if not (math.isfinite(spacing) and spacing > 0):
            raise ValueError(f"spacing: expected a positive length in m, got {spacing!r}")
        out = [np.zeros((0, 3))]
        for R, p, half in self.boxes_W():
            points, _, _ = _box_face_samples(np.asarray(half, float), spacing, 0.0)
            out.append(points @ R.T + p)
        return np.concatenate(out)

    def body_boxes_W(self, body_name: str) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """One body's oriented boxes in the real world at the configuration last set:
        (R_WO, p_WO, half widths); empty for a body without collision geometry.

        Raises:
            ValueError: a body the model does not have (the message lists its bodies).
        """
        if body_name not in self._boxes:
            raise ValueError(
                f"body_name: the model has no body {body_name!r}; its bodies are "
                f"{sorted(self._boxes)}"
            )
        X = self.body_pose_W(body_name)
        R, p = X.rotation().matrix(), X.translation()
        return [(R @ R_BO, R @ p_BO + p, half) for R_BO, p_BO, half in self._boxes[body_name]]

    def joint_motion_W(self, joint_name: str, q: Mapping, step: float = 1e-4) -> np.ndarray:
        """The child's world motion per unit joint coordinate at ``q``: (6,) angular then
        linear velocity (of the point of the child at the world origin), rad or m per rad or
        m of the joint, from a finite difference of the model's forward kinematics.

        Raises:
            ValueError: an unknown joint, a bad configuration or a non-positive step.
        """
        if joint_name not in self._joints:
            raise ValueError(
                f"joint_name: the model has no joint {joint_name!r}; its joints are "
                f"{list(self._joints)}"
            )
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"step: expected a positive value, got {step}")
        q = dict(self.check_configuration(q))
        q.setdefault(joint_name, 0.0)
        child = self._joints[joint_name].child
        self.set_configuration(q)
        X0 = self.body_pose_W(child)
        self.set_configuration({**q, joint_name: q[joint_name] + step})
        X1 = self.body_pose_W(child)
        self.set_configuration(q)
        D = X1 @ X0.inverse()
        w = D.rotation().ToAngleAxis()
        return np.concatenate([w.axis() * w.angle(), D.translation()]) / step

    def body_mass(self, body_name: str) -> float:
        """The model mass of a body (from its geometry and the writer's density), kg.

        Raises:
            ValueError: a body the model does not have (the message lists its bodies).
        """
        if body_name not in self._boxes:
            raise ValueError(
                f"body_name: the model has no body {body_name!r}; its bodies are "
                f"{sorted(self._boxes)}"
            )
        return float(self._plant.GetBodyByName(body_name).default_mass())

    def subtree_mass(self, body_name: str) -> float:
        """The mass of a body and of every body below it in the kinematic tree, kg.

        Raises:
            ValueError: a body the model does not have.
        """
        total = self.body_mass(body_name)
        plant = self._plant
        for index in plant.GetJointIndices():
            joint = plant.get_joint(index)
            if joint.parent_body().name() == body_name and joint.child_body().name() != body_name:
                total += self.subtree_mass(joint.child_body().name())
        return total

    def ancestor_joints(self, body_name: str) -> list[str]:
        """The movable joints from ``body_name`` up to the root, nearest first (empty for
        the root or a body no joint moves)."""
        by_child = {info.child: name for name, info in self.joints.items()}
        out, body = [], body_name
        while body in by_child and by_child[body] not in out:
            out.append(by_child[body])
            body = self.joints[by_child[body]].parent
        return out

    def body_id(self, body_name: str) -> int:
        """The id a push command's ``link`` names the body by.

        ``body_<id>`` links (as the object-model writer names them) keep their perceived
        body id. The other links of a model (a catalog or user model: ``scissors_link_a``)
        are numbered after the largest such id, in the model's order, so that the
        re-perception learns which body a push acts on from the command
        (:func:`planning.reperception.pushed_body`) for every model. -1 for another link
        without contact candidates (none can be pushed).
        """
        m = _PERCEIVED_BODY.fullmatch(body_name)
        if m:
            return int(m.group(1))
        names = [b for b in self._candidates if not _PERCEIVED_BODY.fullmatch(b)]
        if body_name not in names:
            return -1
        perceived = [
            int(m.group(1)) for b in self._candidates if (m := _PERCEIVED_BODY.fullmatch(b))
        ]
        return max(perceived, default=-1) + 1 + names.index(body_name)


def target_model_from_kinematic_model(
    model: KinematicModel,
    *,
    X_WM=None,
    name: str = "discovered_object",
    object_model_config: ObjectModelConfig | None = None,
    sample_spacing: float = 0.01,
    edge_margin: float = 0.015,
) -> TargetModel:
    """Builds the :class:`TargetModel` of a perceived ``KinematicModel``.

    The model is written as SDFormat by :func:`perception.object_model.object_model_sdf`
    (box geometry per body, joints named ``joint_<parent>_<child>``, links ``body_<id>``),
    parsed into its own ``MultibodyPlant`` and ``SceneGraph``; the observed joint ranges are
    the joints' ``q_range`` (widened to any observed ``q``), not the SDF limits (which carry
    the object model's own margin).

    Args:
        model: an ok ``KinematicModel`` (frame "world", or "camera" with ``X_WM``).
        X_WM: (4, 4) pose of the model's frame in the world (e.g. the camera pose ``X_WC``
            for a camera-frame model); identity by default.
        name: the SDF model name.
        object_model_config: geometry and inertia of the SDF (see ``ObjectModelConfig``).
        sample_spacing, edge_margin: as for :class:`TargetModel`.

    Returns:
        The target model; joint coordinates are relative to the first observed frame.

    Raises:
        ValueError: a model that is not ok or has no revolute or prismatic joint, or a bad
            ``X_WM``.
    """
    if not isinstance(model, KinematicModel):
        raise ValueError(f"model: expected a KinematicModel, got {type(model).__name__}")
    if model.frame == "camera" and X_WM is None:
        raise ValueError(
            "X_WM: a camera-frame model needs the camera pose in the world (X_WM = X_WC)"
        )
    sdf = object_model_sdf(model, name=name, config=object_model_config, X_WM=X_WM)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    Parser(plant).AddModelsFromString(sdf, "sdf")
    plant.Finalize()
    ranges = {}
    for j in model.joints:
        if j.type not in ("revolute", "prismatic"):
            continue
        lo, hi = float(j.q_range[0]), float(j.q_range[1])
        if j.q is not None and np.any(np.isfinite(j.q)):
            q = j.q[np.isfinite(j.q)]
            lo, hi = min(lo, float(q.min())), max(hi, float(q.max()))
        ranges[joint_name(j.parent, j.child)] = (lo, hi)
    # The static background's box holds every static feature (the table top included):
    # the clearance check would refuse every pre-push point, so it is left out there.
    static = [link_name(b.id) for b in model.bodies if b.static]
    # Their features themselves are where something stands still: obstacles for the
    # pre-push pose (the cupboard's picture cube beside its open door).
    static_points = [b.points for b in model.bodies if b.static and len(b.points)]
    obstacles = None
    if static_points:
        X = RigidTransform() if X_WM is None else X_WM
        X = X.GetAsMatrix4() if isinstance(X, RigidTransform) else np.asarray(X, dtype=float)
        p_M = np.concatenate(static_points)
        obstacles = p_M @ X[:3, :3].T + X[:3, 3]
    target_model = TargetModel(
        plant,
        scene_graph=scene_graph,
        joint_ranges=ranges,
        sample_spacing=sample_spacing,
        edge_margin=edge_margin,
        clearance_exclude=static,
        obstacle_points_W=obstacles,
    )
    target_model._owner = builder.Build()  # keeps the plant's owner alive
    return target_model


# --------------------------------------------------------------------------- contact choice


@dataclass(frozen=True, kw_only=True)
class ContactChoice:
    """Where and which way to push one joint.

    Fields:
        joint: the joint's name.
        body: the body pushed.
        p_B: (3,) the contact point in the body frame, m.
        contact_point_W: (3,) the point the fingertip touches (its height raised to the
            lowest fingertip height when the link is thinner), world, m.
        direction_W: (3,) unit push direction, world.
        normal_W: (3,) outward normal of the face pushed, world.
        normal_B: (3,) the same normal in the body frame.
        gain: ``|dp/dq|`` along the direction, m per rad or m per m.
        sign: +1 or -1, the sign of the joint motion this push causes.
        num_candidates: how many candidates were considered.
        rejected: reason -> number of candidates rejected for it.
    """

    joint: str
    body: str
    p_B: np.ndarray
    contact_point_W: np.ndarray
    direction_W: np.ndarray
    normal_W: np.ndarray
    normal_B: np.ndarray
    gain: float
    sign: int
    num_candidates: int
    rejected: dict = field(default_factory=dict)


def _among_obstacles(pre: np.ndarray, obstacles: np.ndarray, config) -> np.ndarray:
    """(M,) whether each pre-push fingertip centre has at least two static points (higher
    than ``obstacle_min_height`` above the table: the table's own features do not count)
    within the fingertip radius plus ``obstacle_margin``."""
    high = obstacles[obstacles[:, 2] > config.table_height + config.obstacle_min_height]
    if len(high) < 2 or len(pre) == 0:
        return np.zeros(len(pre), dtype=bool)
    counts = cKDTree(high).query_ball_point(
        pre, config.fingertip_radius + config.obstacle_margin, return_length=True
    )
    return np.asarray(counts) >= 2


def _meets_first(
    contact: np.ndarray,
    u: np.ndarray,
    points: np.ndarray,
    config: TargetMpcConfig,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """(M,) whether the fingertip pushed along ``u[i]`` onto ``contact[i]`` would meet
    ``config.path_min_points`` or more of ``points`` before the contact: in the band its
    rod sweeps above it or in its sphere's (see ``TargetMpcConfig.path_look_ahead``).
    ``normals`` (M, 3): the pushed faces' outward normals; with
    ``config.path_skip_pushed_face`` the points on each face's plane are left out."""
    out = np.zeros(len(contact), dtype=bool)
    if len(points) < config.path_min_points or len(contact) == 0:
        return out
    r, margin = config.fingertip_radius, config.path_margin
    reach = math.hypot(config.path_look_ahead, config.path_tool_height + r + margin)
    near = cKDTree(points).query_ball_point(contact, reach)
    z = np.array([0.0, 0.0, 1.0])
    for i, idx in enumerate(near):
        if len(idx) < config.path_min_points:
            continue
        rel = points[idx] - contact[i]
        side = np.cross(z, u[i])
        if np.linalg.norm(side) < 1e-9:  # a vertical push: any side
            side = np.array([1.0, 0.0, 0.0])
        side /= np.linalg.norm(side)
        up = np.cross(u[i], side)
        t, lateral, height = rel @ u[i], rel @ side, rel @ up
        ahead = (t < -config.path_tolerance) & (t >= -config.path_look_ahead)
        rod = (height > r) & (height <= config.path_tool_height) & (np.abs(lateral) <= r + margin)
        sphere = np.hypot(lateral, height) <= r + margin
        meets = ahead & (rod | sphere)
        if normals is not None and config.path_skip_pushed_face:
            meets &= np.abs(rel @ normals[i]) > config.path_tolerance
        out[i] = np.count_nonzero(meets) >= config.path_min_points
    return out


def _inside_boxes(points: np.ndarray, boxes, inflate: float) -> np.ndarray:
    """(N,) True where a point is inside any of the oriented boxes grown by ``inflate``."""
    inside = np.zeros(len(points), dtype=bool)
    for R, p, half in boxes:
        local = (points - p) @ R
        inside |= np.all(np.abs(local) < half + inflate, axis=1)
    return inside


def _check_scene_points(points) -> np.ndarray:
    """``scene_points_W`` as an (N, 3) array (N = 0 for None); ValueError when bad."""
    if points is None:
        return np.zeros((0, 3))
    try:
        points = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"scene_points_W: expected (N, 3) points in m, got {type(points).__name__}"
        ) from None
    if points.size == 0:
        return np.zeros((0, 3))
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise ValueError(f"scene_points_W: expected finite (N, 3) points, got shape {points.shape}")
    return points


def _pushed_side(
    model: TargetModel, info: JointInfo, config: TargetMpcConfig, *, other: bool = False
):
    """``(body, +1)`` to push a joint's child, ``(parent, -1)`` to push its parent instead
    (see ``TargetMpcConfig.parent_push_mass_ratio``); ``other``: the side not chosen so,
    when the parent can be pushed at all (a floating body with contact candidates)."""
    parent = info.parent
    pushable = parent in model.floating_bodies and parent in model.bodies_with_candidates
    lighter = (
        config.parent_push_mass_ratio > 0
        and pushable
        and model.body_mass(parent) < config.parent_push_mass_ratio * model.subtree_mass(info.child)
    )
    if lighter != (other and pushable):
        return parent, -1
    return info.child, 1


def select_contact(
    model: TargetModel,
    q: Mapping[str, float],
    joint_name: str,
    sign: int,
    config: TargetMpcConfig | None = None,
    *,
    other_side: bool = False,
    scene_points_W=None,
) -> tuple[ContactChoice | None, str]:
    """Chooses the contact point and push direction that move a joint most efficiently.

    Args:
        model: the discovered model.
        q: the current joint configuration estimate (joint name -> rad or m).
        joint_name: the joint to move.
        sign: +1 to increase the joint coordinate, -1 to decrease it.
        config: the planner parameters (reach, heights, alignment, projection).
        other_side: push the side of the joint that ``parent_push_mass_ratio`` does not
            choose, where there is one (see ``TargetMpcConfig.parent_push_mass_ratio``).
        scene_points_W: None, or (N, 3) points of the scene in the world (e.g. the depth
            points above the table): candidates whose fingertip path would meet one of
            them before the contact (see ``TargetMpcConfig.path_look_ahead``) are
            refused unless every candidate is.

    Returns:
        ``(choice, "")``, or ``(None, why)`` when no candidate can be pushed (the reason
        lists how many candidates failed each test).

    Raises:
        ValueError: an unknown joint or a sign other than +1 / -1.
    """
    config = config or TargetMpcConfig()
    if joint_name not in model.joints:
        raise ValueError(
            f"joint_name: the model has no joint {joint_name!r}; its joints are "
            f"{list(model.joints)}"
        )
    if sign not in (1, -1):
        raise ValueError(f"sign: expected +1 or -1, got {sign!r}")
    info = model.joints[joint_name]
    model.set_configuration(q)
    body, side = _pushed_side(model, info, config, other=other_side)
    if body not in model.bodies_with_candidates:
        return None, (
            f"no contact candidates on {body!r}, the {'child' if side > 0 else 'parent'} "
            f"link of {joint_name!r} (no collision geometry and no link points)"
        )
    p_B, n_B = model.candidates(body)
    X_WB = model.body_pose_W(body)
    R_WB = X_WB.rotation().matrix()
    p_W = p_B @ R_WB.T + X_WB.translation()
    n_W = n_B @ R_WB.T
    if side > 0:
        v = sign * model.point_velocities_W(body, p_B, joint_name)
    else:
        # A point of the parent moves against the child: minus the velocity the same
        # world point would have as a point of the child (the parent held still).
        X_WC = model.body_pose_W(info.child)
        R_WC = X_WC.rotation().matrix()
        p_C = (p_W - X_WC.translation()) @ R_WC
        v = -sign * model.point_velocities_W(info.child, p_C, joint_name)
    speed = np.linalg.norm(v, axis=1)
    v_h = v.copy()
    v_h[:, 2] = 0.0
    speed_h = np.linalg.norm(v_h, axis=1)
    planar = speed_h >= config.plane_keep_fraction * speed
    u = np.where(planar[:, None], v_h, v)
    gain = np.where(planar, speed_h, speed)
    u = u / np.maximum(gain, 1e-12)[:, None]

    z0 = config.table_height
    height = p_W[:, 2] - z0
    contact = p_W.copy()
    contact[:, 2] = np.maximum(p_W[:, 2], z0 + config.min_contact_height)
    r = config.fingertip_radius
    pre = contact - u * (r + config.pre_push_offset)
    end = contact + u * (config.max_push_distance - r)
    arm = np.asarray(config.arm_position_W, dtype=float)

    def reach(x):
        return np.linalg.norm(x[:, :2] - arm[:2], axis=1)

    tests = [
        ("moves too little (near the axis)", gain >= config.min_gain),
        ("face not facing the fingertip", -np.einsum("ij,ij->i", n_W, u) >= config.face_alignment),
        ("below the table or too low", height >= config.min_point_height),
        ("too high", height <= config.max_contact_height),
        (
            "fingertip path below the table",
            np.minimum(pre[:, 2], end[:, 2]) >= z0 + min(config.min_contact_height, r),
        ),
        (
            "out of the arm's reach",
            (np.minimum(reach(pre), reach(end)) >= config.min_reach)
            & (np.maximum(reach(pre), reach(end)) <= config.max_reach),
        ),
    ]
    ok = np.ones(len(p_B), dtype=bool)
    rejected = {}
    for reason, passed in tests:
        failed = ok & ~passed
        if np.any(failed):
            rejected[reason] = int(np.count_nonzero(failed))
        ok &= passed
    if np.any(ok):
        blocked = ok & _inside_boxes(pre, model.boxes_W(), 0.9 * r)
        if np.any(blocked):
            rejected["pre-push point inside the object"] = int(np.count_nonzero(blocked))
        ok &= ~blocked
    if np.any(ok):
        blocked = ok & _among_obstacles(pre, model.obstacle_points_W, config)
        if np.any(blocked):
            rejected["pre-push point on a static object"] = int(np.count_nonzero(blocked))
        ok &= ~blocked
    scene = _check_scene_points(scene_points_W)
    if np.any(ok) and len(scene):
        blocked = np.zeros(len(p_B), dtype=bool)
        blocked[ok] = _meets_first(contact[ok], u[ok], scene, config, n_W[ok])
        if np.any(blocked) and not np.all(blocked[ok]):
            rejected["fingertip path meets another surface first"] = int(np.count_nonzero(blocked))
            ok &= ~blocked
    if not np.any(ok):
        detail = ", ".join(f"{n} {why}" for why, n in rejected.items()) or "none sampled"
        return None, (
            f"no contact on {body!r} can push joint {joint_name!r} "
            f"{'up' if sign > 0 else 'down'} ({len(p_B)} candidates: {detail}); pulling is "
            "not planned"
        )
    # Largest gain; near-ties (within 1 %) go to the best face alignment (within 0.01),
    # then to the points farthest from their face's edges (capped, see
    # TargetModel.edge_scores), then to the contact heights nearest the preferred one.
    align = -np.einsum("ij,ij->i", n_W, u)
    near = ok & (gain >= 0.99 * np.max(np.where(ok, gain, -np.inf)))
    near &= align >= np.max(np.where(near, align, -np.inf)) - 0.01
    edge = model.edge_scores(body)
    near &= edge >= np.max(np.where(near, edge, -np.inf)) - 1e-9
    off = np.abs(contact[:, 2] - z0 - config.preferred_contact_height)
    near &= off <= np.min(np.where(near, off, np.inf)) + 0.005
    # Finally the middle of what is left (not an arbitrary end of a row of equal points).
    middle = contact[near].mean(axis=0)
    spread = np.linalg.norm(contact - middle, axis=1)
    i = int(np.argmin(np.where(near, spread, np.inf)))
    return (
        ContactChoice(
            joint=joint_name,
            body=body,
            p_B=p_B[i].copy(),
            contact_point_W=contact[i],
            direction_W=u[i],
            normal_W=n_W[i],
            normal_B=n_B[i].copy(),
            gain=float(gain[i]),
            sign=int(sign),
            num_candidates=len(p_B),
            rejected=rejected,
        ),
        "",
    )


def first_touch(
    command: PushCommand,
    points_W,
    *,
    radius: float,
    look_ahead: float,
    min_points: int = 3,
    look_forward: float = 0.0,
) -> PushCommand:
    """The command with its contact point moved back along the push to the first surface
    the fingertip would touch, seen in a point cloud (e.g. the depth points above the table).

    A model's link box is where its features were; a drawer's handle or a door's knob can
    stand out in front of it, and the fingertip, counting the push distance from the box's
    face, would push that much too far (a drawer closed 88 mm by a 36 mm push). The points
    within ``radius`` of the push line (the fingertip's swept cylinder) that lie between
    ``look_ahead`` before the contact point and the contact point give the first touch:
    the ``min_points``-th nearest of them along the push (a stray depth pixel does not
    count). With fewer such points the command is returned unchanged, or, with
    ``look_forward``, moved *along* the push to the first surface up to that far beyond
    the contact point: the box face can stand in front of the real one (a drawer's box
    reaches out to its handle, and a push planned above the handle then spent its whole
    distance in the air, three pushes in a row).

    Args:
        command: the planned push.
        points_W: (N, 3) points of the objects in the world, m (N may be 0).
        radius: the fingertip's radius plus a margin, m (> 0).
        look_ahead: how far before the planned contact to look, m (>= 0; e.g. the
            pre-push gap: a surface nearer the fingertip than that would be inside the
            pre-push pose).
        min_points: how many points make a surface.
        look_forward: how far beyond the planned contact to look when nothing is before
            it, m (>= 0; 0: never forward).

    Returns:
        The command, its contact point moved by at most ``look_ahead`` against the push
        or ``look_forward`` along it.

    Raises:
        ValueError: bad points or parameters.
    """
    if not isinstance(command, PushCommand):
        raise ValueError(f"command: expected a PushCommand, got {type(command).__name__}")
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius: expected a positive distance in m, got {radius}")
    if not (math.isfinite(look_ahead) and look_ahead >= 0):
        raise ValueError(f"look_ahead: expected a distance >= 0 in m, got {look_ahead}")
    if not (math.isfinite(look_forward) and look_forward >= 0):
        raise ValueError(f"look_forward: expected a distance >= 0 in m, got {look_forward}")
    if int(min_points) != min_points or min_points < 1:
        raise ValueError(f"min_points: expected an integer >= 1, got {min_points}")
    points = np.asarray(points_W, dtype=float).reshape(-1, 3) if np.size(points_W) else None
    if points is None:
        return command
    if not np.all(np.isfinite(points)):
        raise ValueError("points_W: expected finite (N, 3) points")
    d = np.asarray(command.direction_W, dtype=float)
    c = np.asarray(command.contact_point_W, dtype=float)
    rel = points - c
    t = rel @ d
    off = np.linalg.norm(rel - t[:, None] * d, axis=1)
    near = (off <= radius) & (t >= -look_ahead) & (t <= 0.0)
    if np.count_nonzero(near) < min_points:
        near = (off <= radius) & (t > 0.0) & (t <= look_forward)
        if np.count_nonzero(near) < min_points:
            return command
    first = float(np.sort(t[near])[int(min_points) - 1])
    return replace(command, contact_point_W=c + first * d)


# --------------------------------------------------------------------------- the QP

_BIG = 1e6


class _Qp:
    """The horizon QP with cvxpy parameters (DPP: compiled once per horizon and weights)."""

    def __init__(self, horizon: int, w_stage: float, w_term: float, w_effort: float):
        H = horizon
        self.d = cp.Variable(H, nonneg=True)
        self.e0 = cp.Parameter()  # (q0 - target) / tol
        self.b = cp.Parameter()  # nominal joint motion per unit d_k / d_max, in tols
        self.b_max_s = cp.Parameter()  # side * pessimistic motion per unit d_k / d_max
        self.e0_s = cp.Parameter()  # side * e0
        self.bound_s = cp.Parameter()  # side * (range bound - target) / tol, push side
        cum = cp.cumsum(self.d)
        e = self.e0 + self.b * cum
        cost = w_term * cp.square(e[H - 1]) + w_effort * cp.sum_squares(self.d)
        if H > 1:
            cost += w_stage * cp.sum_squares(e[: H - 1])
        # The range constraint on the side the pushes move to (side = +1: the upper bound).
        self.problem = cp.Problem(
            cp.Minimize(cost), [self.d <= 1.0, self.e0_s + self.b_max_s * cum <= self.bound_s]
        )


_QPS: dict[tuple, _Qp] = {}


def solve_push_distances(
    q0: float,
    target: float,
    *,
    gain: float,
    efficiency: float,
    pessimistic_efficiency: float,
    lower: float,
    upper: float,
    tolerance: float,
    config: TargetMpcConfig | None = None,
    ahead: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, str]:
    """Solves the horizon QP for the push distances that bring one joint to its target.

    Model: ``q_{k+1} = q_k + s * eta * d_k / gain`` with ``s = sign(target - q0)``; cost
    ``sum_k w_stage e_k^2 + w_term e_H^2 + w_effort sum_k (d_k / d_max)^2`` with
    ``e_k = (q_k - target) / tolerance``; constraints ``0 <= d_k <= d_max`` and, with the
    pessimistic efficiency, ``q_k`` within ``[lower, upper]`` on the side the pushes move to
    (and, with ``config.overshoot_guard``, no farther than one tolerance past the target).

    Args:
        q0: the current joint value, rad or m.
        target: the target, rad or m.
        gain: contact motion per unit joint motion ``|dp/dq|`` (> 0), m/rad or m/m.
        efficiency: the estimated efficiency ``eta`` (> 0).
        pessimistic_efficiency: the efficiency the range constraint assumes (>= eta).
        lower, upper: the allowed range (observed range plus margin), rad or m.
        tolerance: the target tolerance (> 0), for scaling the cost.
        config: horizon, push limits, weights and solver.
        ahead: the joint may already be up to this much farther along the pushes'
            direction than ``q0`` (pushes not re-perceived, ``MpcState.unseen``), rad or
            m (>= 0); the range and overshoot bounds hold from there.

    Returns:
        ``(d, q, status)``: the H push distances (m), the H + 1 predicted joint values
        (nominal efficiency, starting with ``q0``) and the solver status ("optimal", ...).

    Raises:
        ValueError: non-finite or non-positive gain, efficiency or tolerance.
    """
    config = config or TargetMpcConfig()
    for name, v in (("gain", gain), ("efficiency", efficiency), ("tolerance", tolerance)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: expected a finite positive value, got {v}")
    if not (math.isfinite(pessimistic_efficiency) and pessimistic_efficiency >= efficiency):
        raise ValueError(
            f"pessimistic_efficiency: expected a finite value >= efficiency ({efficiency}), "
            f"got {pessimistic_efficiency}"
        )
    for name, v in (("q0", q0), ("target", target)):
        if not math.isfinite(v):
            raise ValueError(f"{name}: expected a finite value, got {v}")
    if not (math.isfinite(ahead) and ahead >= 0):
        raise ValueError(f"ahead: expected a finite value >= 0, got {ahead}")
    H = int(config.horizon)
    key = (H, config.stage_weight, config.terminal_weight, config.effort_weight)
    qp = _QPS.get(key)
    if qp is None:
        qp = _QPS[key] = _Qp(*key)
    s = 1.0 if target >= q0 else -1.0
    d_max = config.max_push_distance
    bound = upper if s > 0 else lower
    if config.overshoot_guard:
        # Pushing only: an overshoot may be impossible to undo, so even the pessimistic
        # prediction stops within the tolerance past the target.
        bound = min(bound, target + tolerance) if s > 0 else max(bound, target - tolerance)
    if ahead > 0 and s * (bound - q0) >= 0:
        # No farther than the bound from where the joint may already be; at worst no push
        # (not an infeasible QP: plan_push's shortest-push check says why).
        bound = q0 + s * max(0.0, s * (bound - q0) - ahead)
    qp.e0.value = (q0 - target) / tolerance
    qp.b.value = s * efficiency * d_max / gain / tolerance
    qp.b_max_s.value = pessimistic_efficiency * d_max / gain / tolerance
    qp.e0_s.value = s * (q0 - target) / tolerance
    qp.bound_s.value = s * float(np.clip((bound - target) / tolerance, -_BIG, _BIG))
    try:
        qp.problem.solve(solver=config.solver)
    except cp.SolverError as e:
        return np.zeros(H), np.full(H + 1, q0), f"solver error: {e}"
    status = qp.problem.status
    if qp.d.value is None or status not in ("optimal", "optimal_inaccurate"):
        return np.zeros(H), np.full(H + 1, q0), str(status)
    d = np.clip(np.asarray(qp.d.value, dtype=float), 0.0, 1.0) * d_max
    q = q0 + s * efficiency / gain * np.concatenate([[0.0], np.cumsum(d)])
    return d, q, str(status)


# --------------------------------------------------------------------------- planning


@dataclass(frozen=True, kw_only=True)
class MpcState:
    """What the closed loop has learned so far.

    Fields:
        efficiency: face key (see ``PushPlan.face_key``) -> estimated push efficiency.
        observations: face key -> number of efficiency observations.
        stalls: joint name -> consecutive pushes that did (almost) not move the joint.
        other_side: joint name -> True to push the side of the joint that
            ``parent_push_mass_ratio`` does not choose (toggled by a stall in which the
            tool moved, or one that could not extend the push further).
        slack: face key -> the travel past the modelled surface that stalls with nothing
            moving showed free, m: the next pushes on that face are that much longer.
        drag: efficiency key -> {other joint -> (low, high)}: the hull of the observed
            ratios of the other joint's motion to the pushed joint's in pushes that moved
            it (see ``TargetMpcConfig.drag_guard``).
        unseen: joint name -> (low, high): how far pushes that were not re-perceived may
            have moved the joint without the estimate knowing (each between 0 and its
            pessimistic motion), rad or m; once ``blind`` reaches
            ``TargetMpcConfig.unseen_after``, the range and overshoot constraints hold for
            the whole interval (a drawer whose front the arm hid moved 5.1 mm in each of
            three such pushes, counted as stalls, and passed its target by 7.5 mm).
        blind: joint name -> pushes in a row on it that were not re-perceived.
        responses: face key -> ``((distance, motion), ...)``: each re-perceived
            push's commanded distance (m, with its free travel) and the motion of its
            joint the way it was pushed (rad or m); the drag guard bounds a longer push's
            motion by them (see :func:`longest_guarded_push`).
        faces: efficiency key -> ``((p_B, normal_B), ...)``: the faces of that side
            pushed so far, each as its latest contact point and outward normal in the
            pushed body's frame; the first face's key is the efficiency key itself, the
            i-th's (from 2) ``"<efficiency key> face <i>"`` (see
            ``TargetMpcConfig.same_face_m``).
        pushes: pushes made so far.
    """

    efficiency: dict = field(default_factory=dict)
    observations: dict = field(default_factory=dict)
    stalls: dict = field(default_factory=dict)
    other_side: dict = field(default_factory=dict)
    slack: dict = field(default_factory=dict)
    drag: dict = field(default_factory=dict)
    unseen: dict = field(default_factory=dict)
    blind: dict = field(default_factory=dict)
    responses: dict = field(default_factory=dict)
    faces: dict = field(default_factory=dict)
    pushes: int = 0


@dataclass(frozen=True, kw_only=True)
class PushPlan:
    """The planner's decision and report.

    Fields:
        status: "moving", "reached", "infeasible" or "budget spent".
        message: a human-readable account (why, when not moving).
        command: the push to execute (None unless moving).
        joint: the joint this push moves (None when no push).
        q: the configuration estimate the plan started from.
        target: the target configuration.
        errors: joint name -> target minus estimate, rad or m.
        q_predicted: the joint's predicted value after the push (nominal efficiency).
        q_pessimistic: the joint's value after the push with the pessimistic efficiency.
        unit_motion: the predicted joint motion of the push with efficiency 1, rad or m
            (of the push beyond ``slack``).
        slack: the part of the push distance added for the travel earlier stalls showed
            free (``MpcState.slack``), m; the command's distance includes it.
        horizon_d: the QP's push distances over the horizon, m.
        horizon_q: the QP's predicted joint values over the horizon (first = q).
        contact: the contact choice.
        efficiency: the efficiency used.
        efficiency_key: the side of the joint pushed: the joint's name, or
            ``"<joint> via <body>"`` when the other side of the joint is pushed (see
            ``MpcState.other_side``); what the push drags along is learned under it
            (``MpcState.drag``).
        face_key: the face of that side pushed, the key of ``MpcState.efficiency``,
            ``slack`` and ``responses`` the push's numbers came from and its outcome goes
            to (see ``MpcState.faces``).
        joint_type: the pushed joint's type ("revolute" or "prismatic"; "" when no push).
    """

    status: str
    message: str
    command: PushCommand | None = None
    joint: str | None = None
    q: dict = field(default_factory=dict)
    target: dict = field(default_factory=dict)
    errors: dict = field(default_factory=dict)
    q_predicted: float = float("nan")
    q_pessimistic: float = float("nan")
    unit_motion: float = 0.0
    slack: float = 0.0
    horizon_d: tuple = ()
    horizon_q: tuple = ()
    contact: ContactChoice | None = None
    efficiency: float = float("nan")
    efficiency_key: str | None = None
    face_key: str | None = None
    joint_type: str = ""

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"status: expected one of {STATUSES}, got {self.status!r}")


def check_target(model: TargetModel, target) -> dict:
    """Validates a target against the model: joints it has, values inside the observed range.

    Args:
        model: the discovered model.
        target: a target string (see :func:`planning.targets.parse_target`) or a mapping
            joint name -> value (rad or m).

    Returns:
        Joint name -> target value, rad or m.

    Raises:
        ValueError: an unparseable string, an unknown joint (the message lists the model's
            joints), a non-finite value, or a value outside the observed range (the message
            gives the range).
    """
    types = model.joint_types()
    if isinstance(target, str):
        target = parse_target(target, types)
    if not isinstance(target, Mapping) or not target:
        raise ValueError(f"target: expected a non-empty mapping or string, got {target!r}")
    out = {}
    for name, value in target.items():
        if name not in types:
            raise ValueError(
                f"target: the model has no joint {name!r}; its joints are {list(types)}"
            )
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"target[{name!r}]: expected a finite value, got {value}")
        info = model.joints[name]
        if not info.lower <= value <= info.upper:
            raise ValueError(
                f"target[{name!r}]: {format_target(value, info.type)} is outside the observed "
                f"range [{format_target(info.lower, info.type)}, "
                f"{format_target(info.upper, info.type)}]"
            )
        out[name] = value
    return out


def _check_q(model: TargetModel, q, names) -> dict:
    out = model.check_configuration(q)
    missing = [n for n in names if n not in out]
    if missing:
        raise ValueError(f"q: no estimate for the target joints {missing}")
    return out


def _errors(q, target):
    return {name: value - q[name] for name, value in target.items()}


def _scaled(model, errors, config) -> dict:
    """Joint name -> its error in units of its tolerance."""
    return {n: abs(e) / config.tolerance(model.joints[n].type) for n, e in errors.items()}


def _choose_joint(model, q, target, state, config):
    """Returns (status, message, joint) of the plan's first step (no joint when done)."""
    errors = _errors(q, target)
    scaled = _scaled(model, errors, config)
    pending = [n for n in target if scaled[n] > config.aim_fraction]
    if not pending:
        return "reached", "all target joints are within tolerance", None
    for n in pending:
        # Well within the tolerance already (between the aim and the tolerance's middle),
        # one push that did not move it is enough (laptop, tasks seed 6: three stalled
        # pushes there). Nearer the tolerance's edge the estimate's drift decides: the
        # planar chain (tasks seed 3) stopped after one stall 1.99 deg off in the estimate,
        # 2.46 deg in truth.
        within = scaled[n] <= 0.5 * (1.0 + config.aim_fraction)
        limit = 1 if within else config.max_stalls
        if state.stalls.get(n, 0) >= limit:
            return (
                "infeasible",
                f"joint {n!r} did not move in {state.stalls[n]} pushes in a row with a "
                f"{config.max_force:g} N force cap (blocked, or it needs more force)",
                n,
            )
    return "moving", "", max(pending, key=lambda n: scaled[n])


def _report_errors(model, errors) -> str:
    return ", ".join(f"{n} {format_target(e, model.joints[n].type)}" for n, e in errors.items())


def _pessimistic(eta: float, n: int, config: TargetMpcConfig) -> float:
    factor = 1.0 + config.efficiency_uncertainty / math.sqrt(n + 1)
    return max(eta, min(eta * factor, config.efficiency_bounds[1] * factor))


def _face_name(key: str, i: int) -> str:
    """The memory key of the i-th face of side ``key`` (see ``MpcState.faces``)."""
    return key if i == 0 else f"{key} face {i + 1}"


def _match_face(state: MpcState, key: str, contact: ContactChoice | None, config) -> int:
    """The index of the face of side ``key`` that ``contact`` is on (the number of faces
    seen: a new one)."""
    faces = state.faces.get(key, ())
    if contact is None:
        return 0
    cos = math.cos(math.radians(config.same_face_deg))
    for i, (p_B, n_B) in enumerate(faces):
        near = np.linalg.norm(np.asarray(contact.p_B) - p_B) <= config.same_face_m
        if near and float(np.dot(contact.normal_B, n_B)) >= cos - 1e-12:
            return i
    return len(faces)


def _face_efficiency(
    state: MpcState, key: str, face: str, config, *, for_range: bool = False
) -> tuple[float, int]:
    """The efficiency estimate of a face and its number of observations.

    A face not observed yet starts from the larger of ``initial_efficiency`` and the
    side's other faces' estimates, with no observations (the pessimistic factor of a first
    push): a lower efficiency learned at another face would lengthen its pushes. With
    ``for_range`` and ``config.new_face_borrows_observations``, an estimate taken from
    another face comes with that face's observations (see the option).
    """
    if face in state.efficiency:
        return float(state.efficiency[face]), int(state.observations.get(face, 0))
    names = {_face_name(key, i) for i in range(len(state.faces.get(key, ())))} | {key}
    known = {k: float(state.efficiency[k]) for k in names if k in state.efficiency}
    best = max(known, key=known.get, default=None)
    if best is None or known[best] <= config.initial_efficiency:
        return config.initial_efficiency, 0
    borrow = for_range and config.new_face_borrows_observations
    return known[best], int(state.observations.get(best, 0)) if borrow else 0


def _settled(plan: PushPlan, model: TargetModel, config: TargetMpcConfig) -> PushPlan:
    """A plan that makes no push while every target joint is within its tolerance (if not
    within ``aim_fraction`` of it) is "reached", its reason kept in the message."""
    if plan.status not in ("infeasible", "budget spent") or not plan.errors:
        return plan
    if any(abs(e) > config.tolerance(model.joints[n].type) for n, e in plan.errors.items()):
        return plan
    return replace(
        plan,
        status="reached",
        message=f"all target joints are within tolerance (no further push: {plan.message})",
        command=None,
    )


def _in_series(model: TargetModel, joint: str, other: str) -> bool:
    """True when ``other`` is an ancestor or a descendant of ``joint`` in the tree."""
    a, b = model.joints[joint].child, model.joints[other].child
    return other in model.ancestor_joints(a) or joint in model.ancestor_joints(b)


def _drag_bounds(model, joint, key, other, state, config, priors) -> tuple[float, float]:
    observed = state.drag.get(key, {}).get(other)
    if observed is not None:
        lo, hi = (float(v) for v in observed)
        return min(lo, 0.0) * config.drag_safety, max(hi, 0.0) * config.drag_safety
    same_kind = model.joints[joint].type == model.joints[other].type
    if priors and same_kind and _in_series(model, joint, other):
        return -config.drag_prior, config.drag_prior
    return 0.0, 0.0


def drag_limit(
    model: TargetModel,
    q: Mapping,
    joint: str,
    sign: int,
    *,
    key: str | None = None,
    state: MpcState | None = None,
    config: TargetMpcConfig | None = None,
    priors: bool = True,
) -> tuple[float, str | None]:
    """The most ``joint`` may move (toward ``sign``) before a joint it drags may leave its
    observed range plus margin.

    The other joint ``n`` is taken to move by ``c`` times the pushed joint's motion, ``c``
    anywhere in the drag interval: the observed ratios of pushes on ``key`` (the
    efficiency key; ``joint`` by default) widened by ``config.drag_safety``, or before any,
    ``+-config.drag_prior`` for a joint of the same type in series with ``joint`` and 0
    otherwise (see ``TargetMpcConfig.drag_guard``). A joint already outside its range may not
    be dragged farther out.

    Args:
        model: the discovered model.
        q: the configuration estimate (joints without an entry are not guarded).
        joint: the pushed joint.
        sign: +1 or -1, the way the push moves ``joint``.
        key, state, config: the efficiency key, what was learned, the parameters.
        priors: False: only the observed drags limit the motion.

    Returns:
        ``(motion, other)``: the largest motion of ``joint`` (rad or m, >= 0; ``inf`` when
        nothing limits it) and the joint that limits it (None when nothing does).
    """
    config = config or TargetMpcConfig()
    state = state or MpcState()
    key = key or joint
    best, binding = math.inf, None
    for name, info in model.joints.items():
        if name == joint or name not in q or np.ndim(q[name]) != 0:
            continue
        lo_c, hi_c = _drag_bounds(model, joint, key, name, state, config, priors)
        if lo_c == 0.0 and hi_c == 0.0:
            continue
        m = config.margin(info.type)
        value = float(q[name])
        rising = max(sign * lo_c, sign * hi_c, 0.0)  # per unit of the pushed joint's motion
        falling = max(-sign * lo_c, -sign * hi_c, 0.0)
        for rate, room in ((rising, info.upper + m - value), (falling, value - info.lower + m)):
            if rate > 0 and max(room, 0.0) / rate < best:
                best, binding = max(room, 0.0) / rate, name
    return best, binding


def longest_guarded_push(
    motion: float,
    gain: float,
    responses,
    config: TargetMpcConfig | None = None,
) -> float:
    """The longest push (its commanded distance, m, free travel included) that cannot move
    its joint farther than ``motion``, by the pushes already seen on that side.

    A push that travels ``d_i`` and moves the joint ``m_i`` bounds a longer push's motion
    by ``m_i + k (D - d_i)`` and a shorter one's by ``m_i`` (the motion grows with the
    travel, by at most ``k = efficiency_bounds[1] / gain`` per metre: the fingertip drives
    the contact no faster than it moves, within the model's error in the gain); nothing
    moves before the modelled surface, so ``k D`` bounds it too. The motion of a push
    grows faster than its length (the free travel before contact and the contact's
    compliance come first): on the planar chain a push of 9.9 mm turned its joint 0.92 deg
    and one of 17.3 mm 4.41 deg, 1.6 times the pessimistic motion the first's efficiency
    predicted.

    Args:
        motion: the most the joint may move (rad or m, >= 0; ``inf``: no limit).
        gain: the contact's gain (m of contact motion per rad or m of the joint).
        responses: ``((d_i, m_i), ...)``, see ``MpcState.responses``.
        config: the planner parameters.

    Returns:
        The longest commanded distance, m (``inf`` when ``motion`` is).

    Raises:
        ValueError: a gain that is not a positive finite value, or a NaN motion.
    """
    config = config or TargetMpcConfig()
    if not (math.isfinite(gain) and gain > 0):
        raise ValueError(f"gain: expected a positive contact gain, got {gain}")
    if math.isnan(motion):
        raise ValueError(f"motion: expected a motion >= 0 or inf, got {motion}")
    if not math.isfinite(motion):
        return math.inf
    k = config.efficiency_bounds[1] / gain
    best = max(motion, 0.0) / k
    for d_i, m_i in responses:
        m_i = max(float(m_i), 0.0)
        if m_i <= motion:
            best = max(best, float(d_i) + (motion - m_i) / k)
    return best


def plan_push(
    model: TargetModel,
    q: Mapping[str, float],
    target,
    state: MpcState | None = None,
    config: TargetMpcConfig | None = None,
    *,
    budget_left: int | None = None,
    scene_points_W=None,
) -> PushPlan:
    """Plans the next push toward a target configuration (receding-horizon MPC).

    Args:
        model: the discovered model.
        q: the configuration estimate, joint name -> rad or m (must cover the target joints),
            and optionally floating body name -> (4, 4) pose ``X_WB`` (a tool lying free on
            the table moves as a whole when pushed).
        target: a target string or mapping (validated with :func:`check_target`).
        state: what was learned so far (efficiencies, stalls); a fresh one by default.
        config: the planner parameters.
        budget_left: pushes still allowed (None: unlimited); 0 gives "budget spent".
        scene_points_W: None, or (N, 3) points of the scene (see :func:`select_contact`).

    Returns:
        The :class:`PushPlan`: "reached" once every target joint is within
        ``config.aim_fraction`` of its tolerance, or within the tolerance when no push can
        be made.

    Raises:
        ValueError: an invalid target (see :func:`check_target`) or estimate.
    """
    config = config or TargetMpcConfig()
    return _settled(
        _plan_push(model, q, target, state or MpcState(), config, budget_left, scene_points_W),
        model,
        config,
    )


def _plan_push(model, q, target, state, config, budget_left, scene=None) -> PushPlan:
    target = check_target(model, target)
    q = _check_q(model, q, target)
    errors = _errors(q, target)
    base = dict(q=dict(q), target=dict(target), errors=errors)
    status, message, joint = _choose_joint(model, q, target, state, config)
    if status != "moving":
        return PushPlan(status=status, message=message, joint=joint, **base)
    if budget_left is not None and budget_left <= 0:
        return PushPlan(
            status="budget spent",
            message=f"the push budget is spent; errors: {_report_errors(model, errors)}",
            **base,
        )
    plan, dragged = _plan_joint(model, q, target, state, config, joint, errors, base, scene)
    if dragged:
        # The joint with the largest error cannot be pushed without dragging another out
        # of its range: serve the next one (often the dragged joint itself).
        scaled = _scaled(model, errors, config)
        others = [n for n in target if n != joint and scaled[n] > config.aim_fraction]
        for other in sorted(others, key=lambda n: -scaled[n]):
            alt, _ = _plan_joint(model, q, target, state, config, other, errors, base, scene)
            if alt.status == "moving":
                return replace(alt, message=f"{alt.message} ({plan.message})")
    return plan


def _plan_joint(
    model, q, target, state, config, joint, errors, base, scene=None
) -> tuple[PushPlan, bool]:
    """The plan for one joint, and whether only the drag guard blocked it."""
    info = model.joints[joint]
    sign = 1 if errors[joint] > 0 else -1
    other = bool(state.other_side.get(joint, False))
    contact, why = select_contact(
        model, q, joint, sign, config, other_side=other, scene_points_W=scene
    )
    if contact is None and other:  # e.g. the parent's face toward the push is out of reach
        contact, why = select_contact(model, q, joint, sign, config, scene_points_W=scene)
    if contact is None:
        return PushPlan(status="infeasible", message=why, joint=joint, **base), False
    # The other side's efficiency is its own: a stalled side says nothing about it.
    key = joint
    if contact.body != _pushed_side(model, info, config)[0]:
        key = f"{joint} via {contact.body}"
    # So is each face's: free travel and efficiency are the contact's (see same_face_m).
    face = _face_name(key, _match_face(state, key, contact, config))
    eta, n_obs = _face_efficiency(state, key, face, config, for_range=True)
    eta_p = _pessimistic(eta, n_obs, config)
    margin = config.margin(info.type)
    lower, upper = info.lower - margin, info.upper + margin
    tol = config.tolerance(info.type)
    ahead = 0.0  # unseen motion the push's way may have happened
    if state.blind.get(joint, 0) >= config.unseen_after:
        lo_u, hi_u = state.unseen.get(joint, (0.0, 0.0))
        ahead = hi_u if sign > 0 else -lo_u
    d, qs, solver_status = solve_push_distances(
        q[joint],
        target[joint],
        gain=contact.gain,
        efficiency=eta,
        pessimistic_efficiency=eta_p,
        lower=lower,
        upper=upper,
        tolerance=tol,
        config=config,
        ahead=ahead,
    )
    if not solver_status.startswith("optimal"):
        return PushPlan(
            status="infeasible",
            message=f"the MPC found no push for {joint!r} (solver: {solver_status})",
            joint=joint,
            contact=contact,
            **base,
        ), False
    distance = float(d[0])
    if distance < config.min_push_distance:
        # The push the QP wants is too short to execute; make the shortest one if even the
        # pessimistic prediction stays in range, otherwise the range blocks the motion.
        distance = config.min_push_distance
        far = target[joint] + sign * tol
        q_short = q[joint] + sign * (ahead + eta_p * distance / contact.gain)
        unsure = ahead > 0 and config.overshoot_guard
        if (abs(errors[joint]) <= tol or unsure) and sign * (q_short - far) > 0:
            # Already within the tolerance (not within aim_fraction of it), or perhaps
            # closer than estimated (pushes not re-perceived): the shortest push could pass
            # the target by more than it (a door pushed from 1.99 deg off turned 4.7 deg):
            # no push (reached, see _settled).
            why = (
                f" (pushes not re-perceived may have moved it "
                f"{format_target(ahead, info.type)} more)"
                if ahead > 0
                else ""
            )
            return PushPlan(
                status="infeasible",
                message=(
                    f"the shortest push ({config.min_push_distance * 1000:.0f} mm) could "
                    f"take {joint!r} more than the tolerance past its target{why}"
                ),
                joint=joint,
                contact=contact,
                **base,
            ), False
    # Travel that earlier pushes on this side showed free (nothing moved) comes first;
    # the joint moves only with the push beyond it, and the arm reaches max_push_distance.
    slack = min(float(state.slack.get(face, 0.0)), config.max_slack)
    distance = min(distance, config.max_push_distance - slack)
    if config.drag_guard:
        kw = dict(key=key, state=state, config=config)
        motion, dragged = drag_limit(model, q, joint, sign, **kw)
        # Before a side's first push its response is unknown and the motion the drag
        # allows bounds its nominal motion (bounding the pessimistic one, twice that, left
        # no push at all on the planar chain, whose joints all sit at the top of their
        # observed range after discovery). From its first re-perceived push on, the
        # responses seen bound how much more a longer push may move the joint (see
        # longest_guarded_push): an efficiency read from a short push says little about
        # a longer one (the chain, seed 1: 0.92 deg from 9.9 mm, then 4.41 deg from
        # 17.3 mm, 1.6 times its pessimistic motion, which dragged the other joint 0.7 deg
        # beyond its range plus margin).
        responses = state.responses.get(face, ())
        if responses:
            total = longest_guarded_push(motion, contact.gain, responses, config)
            longest = total - slack
        else:
            longest = motion * contact.gain / eta
        if longest < config.min_push_distance:
            d_info = model.joints[dragged]
            return PushPlan(
                status="infeasible",
                message=(
                    f"a push on {joint!r} could drag joint {dragged!r} (at "
                    f"{format_target(q[dragged], d_info.type)}) beyond its observed range "
                    f"[{format_target(d_info.lower, d_info.type)}, "
                    f"{format_target(d_info.upper, d_info.type)}] plus margin"
                ),
                joint=joint,
                contact=contact,
                **base,
            ), True
        distance = min(distance, longest)
    q_pess = q[joint] + sign * eta_p * distance / contact.gain
    worst = q_pess + sign * ahead
    if (sign > 0 and worst > upper + 1e-9) or (sign < 0 and worst < lower - 1e-9):
        return PushPlan(
            status="infeasible",
            message=(
                f"joint {joint!r} at {format_target(q[joint], info.type)} cannot be pushed "
                f"{format_target(config.min_push_distance, 'prismatic')} without risking "
                f"leaving its range [{format_target(lower, info.type)}, "
                f"{format_target(upper, info.type)}]"
            ),
            joint=joint,
            contact=contact,
            **base,
        ), False
    command = PushCommand(
        contact_point_W=contact.contact_point_W,
        direction_W=contact.direction_W,
        distance=distance + slack,
        max_force=config.max_force,
        link=model.body_id(contact.body),
        action="target_mpc",
    )
    unit = sign * distance / contact.gain
    extra = f" + {slack * 1000:.1f} mm free travel" if slack > 0 else ""
    return PushPlan(
        status="moving",
        message=(
            f"push {joint!r} {distance * 1000:.1f} mm{extra} at {contact.body!r} "
            f"(gain {contact.gain:.3f}, efficiency {eta:.2f}); errors: "
            f"{_report_errors(model, errors)}"
        ),
        command=command,
        joint=joint,
        q_predicted=q[joint] + eta * unit,
        q_pessimistic=q_pess,
        unit_motion=unit,
        slack=slack,
        horizon_d=tuple(float(x) for x in d),
        horizon_q=tuple(float(x) for x in qs),
        contact=contact,
        efficiency=eta,
        efficiency_key=key,
        face_key=face,
        joint_type=info.type,
        **base,
    ), False


def update_after_push(
    state: MpcState,
    plan: PushPlan,
    q_observed: Mapping[str, float],
    config: TargetMpcConfig | None = None,
    *,
    observed: bool | None = None,
) -> MpcState:
    """Updates the efficiency estimate, stall count and slack from a push's outcome.

    One observation ``eta_obs = (q_after - q_before) / unit_motion`` (clipped to
    ``efficiency_bounds``) enters a recursive mean ``eta += k (eta_obs - eta)`` with
    ``k = max(1 / (n + 1), efficiency_min_gain)``. A stall (``eta_obs < stall_fraction``)
    is read by what else moved (see the module docstring, step 4): the tool moved (a
    floating body beyond ``still_m`` / ``still_deg``): an efficiency observation, and the
    other side next; nothing moved: no
    efficiency observation, the push's travel past the modelled surface (its distance
    less ``min_push_distance``, where the controller may stop short) becomes the side's
    slack, and the other side is tried once the slack cannot grow; the joint not
    re-perceived (``observed`` False): the stall is counted and the push's pessimistic
    motion is added to what the joint may have moved unseen (``MpcState.unseen``). A push
    that moved its joint by at least its tolerance also records, for every other joint in
    the estimate, the ratio of that joint's motion to the pushed one's (``MpcState.drag``,
    used by :func:`drag_limit`).

    Args:
        state: the state before the push.
        plan: the plan that was executed (status "moving").
        q_observed: the configuration estimate after the push.
        config: the planner parameters.
        observed: whether the pushed joint was re-perceived after the push (None: the
            estimate is taken as observed).

    Returns:
        The new state (``pushes`` counted up; unchanged otherwise when the plan made no push).

    Raises:
        ValueError: ``q_observed`` lacks the pushed joint or holds a non-finite value.
    """
    config = config or TargetMpcConfig()
    if plan.status != "moving" or plan.joint is None:
        return state
    joint = plan.joint
    if joint not in q_observed or not math.isfinite(float(q_observed[joint])):
        raise ValueError(f"q_observed: expected a finite value for joint {joint!r}")
    moved = float(q_observed[joint]) - plan.q[joint]
    ratio = moved / plan.unit_motion if plan.unit_motion != 0 else 0.0
    lo, hi = config.efficiency_bounds
    key = plan.efficiency_key or joint
    face = plan.face_key or key
    eta, n = _face_efficiency(state, key, face, config)
    stalls = dict(state.stalls)
    other_side = dict(state.other_side)
    slack = dict(state.slack)
    unseen = dict(state.unseen)
    blind = dict(state.blind)
    blind[joint] = blind.get(joint, 0) + 1 if observed is False else 0
    learn = True
    if ratio >= config.stall_fraction:
        stalls[joint] = 0
    else:
        stalls[joint] = stalls.get(joint, 0) + 1
        if observed is False:
            learn = False
            lo_u, hi_u = unseen.get(joint, (0.0, 0.0))
            reach = plan.q_pessimistic - plan.q[joint]
            if math.isfinite(reach):
                unseen[joint] = (lo_u + min(0.0, reach), hi_u + max(0.0, reach))
        elif _tool_moved(plan, q_observed, config):
            # The push moved the tool instead of the joint: that says which side to push,
            # not how efficiently this side moves the joint once the tool holds still (the
            # efficiency floor it taught made the next push on that side 50 mm long).
            learn = False
            other_side[joint] = not other_side.get(joint, False)
        else:
            learn = False
            distance = plan.command.distance if plan.command is not None else plan.slack
            free = min(config.max_slack, distance - config.min_push_distance)
            if free > plan.slack + 1e-9:
                slack[face] = free
            else:
                # This side showed no more free travel: try the other side, and come back
                # to this one a push deeper. A push of about ``min_push_distance`` shows
                # none (the controller may stop that short), so without the step the same
                # push is repeated until the joint is given up (the office door at tasks
                # seed 9: three 5 mm pushes on the leaf's far face that ended where its
                # modelled surface begins, 2.01 deg off).
                other_side[joint] = not other_side.get(joint, False)
                slack[face] = min(config.max_slack, plan.slack + config.min_push_distance)
    responses = dict(state.responses)
    if observed is not False and plan.command is not None:
        way = 1.0 if plan.unit_motion >= 0 else -1.0
        responses[face] = (*responses.get(face, ()), (float(plan.command.distance), way * moved))
    drag = dict(state.drag)
    # A drag ratio needs a pushed motion well above the re-perception's noise (the office
    # door at tasks seed 2: a spurious slide's 1-2 mm of noise over a 0.95 deg push read as
    # a drag that forbade every further push).
    enough = abs(moved) >= (config.tolerance(plan.joint_type) if plan.joint_type else 0.0)
    if ratio >= config.stall_fraction and observed is not False and moved != 0.0 and enough:
        seen = dict(drag.get(key, {}))
        for name, before in plan.q.items():
            if name == joint or np.ndim(before) != 0 or name not in q_observed:
                continue
            c = (float(q_observed[name]) - float(before)) / moved
            if math.isfinite(c):
                lo_c, hi_c = seen.get(name, (c, c))
                seen[name] = (min(lo_c, c), max(hi_c, c))
        drag[key] = seen
    efficiency, observations = dict(state.efficiency), dict(state.observations)
    if learn:
        k = max(1.0 / (n + 1), config.efficiency_min_gain)
        efficiency[face] = eta + k * (float(np.clip(ratio, lo, hi)) - eta)
        observations[face] = n + 1
    faces = dict(state.faces)
    if plan.contact is not None:
        seen = list(faces.get(key, ()))
        i = _match_face(state, key, plan.contact, config)
        entry = (
            np.array(plan.contact.p_B, dtype=float),
            np.array(plan.contact.normal_B, dtype=float),
        )
        seen[i : i + 1] = [entry]
        faces[key] = tuple(seen)
    return replace(
        state,
        efficiency=efficiency,
        observations=observations,
        stalls=stalls,
        other_side=other_side,
        slack=slack,
        drag=drag,
        unseen=unseen,
        blind=blind,
        responses=responses,
        faces=faces,
        pushes=state.pushes + 1,
    )


def _tool_moved(plan: PushPlan, q_observed: Mapping, config: TargetMpcConfig) -> bool:
    """True when a push that did not move its joint moved a floating body of the object
    (farther than ``config.still_m`` or turned more than ``config.still_deg``)."""
    for name, before in plan.q.items():
        if np.ndim(before) != 2 or name not in q_observed:
            continue
        A, B = np.asarray(before, dtype=float), np.asarray(q_observed[name], dtype=float)
        if np.linalg.norm(B[:3, 3] - A[:3, 3]) > config.still_m:
            return True
        turn = Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()
        if math.degrees(float(turn)) > config.still_deg:
            return True
    return False


def reactive_plan(
    model: TargetModel,
    q: Mapping[str, float],
    target,
    config: TargetMpcConfig | None = None,
    *,
    budget_left: int | None = None,
    scene_points_W=None,
) -> PushPlan:
    """The baseline's next push: same joint and contact choice, distance ``k * |error|``.

    No prediction: the distance is the fixed gain (``reactive_gain_m_per_rad`` or
    ``reactive_gain_m_per_m``) times the joint error, clipped to the push limits; no
    efficiency estimate, no range constraint.

    Args, Returns and Raises: as :func:`plan_push`.
    """
    config = config or TargetMpcConfig()
    return _settled(
        _reactive_plan(model, q, target, config, budget_left, scene_points_W), model, config
    )


def _reactive_plan(model, q, target, config, budget_left, scene=None) -> PushPlan:
    target = check_target(model, target)
    q = _check_q(model, q, target)
    errors = _errors(q, target)
    base = dict(q=dict(q), target=dict(target), errors=errors)
    status, message, joint = _choose_joint(model, q, target, MpcState(), config)
    if status != "moving":
        return PushPlan(status=status, message=message, joint=joint, **base)
    if budget_left is not None and budget_left <= 0:
        return PushPlan(status="budget spent", message="the push budget is spent", **base)
    info = model.joints[joint]
    sign = 1 if errors[joint] > 0 else -1
    contact, why = select_contact(model, q, joint, sign, config, scene_points_W=scene)
    if contact is None:
        return PushPlan(status="infeasible", message=why, joint=joint, **base)
    k = config.reactive_gain_m_per_rad if info.type == "revolute" else config.reactive_gain_m_per_m
    distance = float(
        np.clip(k * abs(errors[joint]), config.min_push_distance, config.max_push_distance)
    )
    command = PushCommand(
        contact_point_W=contact.contact_point_W,
        direction_W=contact.direction_W,
        distance=distance,
        max_force=config.max_force,
        link=model.body_id(contact.body),
        action="reactive",
    )
    return PushPlan(
        status="moving",
        message=f"reactive push {joint!r} {distance * 1000:.1f} mm",
        command=command,
        joint=joint,
        unit_motion=sign * distance / contact.gain,
        contact=contact,
        **base,
    )


# --------------------------------------------------------------------------- closed loop


@dataclass(frozen=True, kw_only=True)
class PushRecord:
    """One push of the closed loop.

    Fields:
        plan: the plan executed.
        q_before, q_after: the estimates before and after the push.
        in_range: True when every joint after the push is within its observed range plus
            margin.
    """

    plan: PushPlan
    q_before: dict
    q_after: dict
    in_range: bool


@dataclass(frozen=True, kw_only=True)
class ManipulationResult:
    """The outcome of a closed-loop manipulation.

    Fields:
        reached: True when every target joint ended within tolerance.
        reason: why the loop stopped: "reached", "budget spent" or "infeasible".
        message: details (the last plan's message).
        target: the target configuration.
        q_final: the last estimate.
        errors: joint name -> final target minus estimate, rad or m.
        history: the pushes made, in order.
        state: the final learning state (efficiencies).
    """

    reached: bool
    reason: str
    message: str
    target: dict
    q_final: dict
    errors: dict
    history: tuple[PushRecord, ...]
    state: MpcState

    @property
    def num_pushes(self) -> int:
        return len(self.history)


def _in_range(model: TargetModel, q: Mapping[str, float], config: TargetMpcConfig) -> bool:
    for name, value in q.items():
        info = model.joints.get(name)
        if info is None:
            continue
        m = config.margin(info.type)
        if not info.lower - m - 1e-9 <= value <= info.upper + m + 1e-9:
            return False
    return True


def _estimate(estimate_q, model):
    out = estimate_q()
    if isinstance(out, tuple):
        if len(out) != 2 or not isinstance(out[1], TargetModel):
            raise ValueError(
                "estimate_q: expected a mapping or a (mapping, TargetModel) pair, got a "
                f"tuple of {len(out)}"
            )
        return dict(out[0]), out[1]
    return dict(out), model


def _was_observed(outcome, joint: str) -> bool | None:
    """What ``execute`` said about the re-perception of ``joint`` (None: nothing)."""
    if isinstance(outcome, bool):
        return outcome
    if isinstance(outcome, Mapping) and isinstance(outcome.get(joint), Mapping):
        return bool(outcome[joint].get("observed", False))
    return None


def _run_loop(
    model, estimate_q, execute, target, budget, config, planner, scene_points=None
) -> ManipulationResult:
    if int(budget) != budget or budget < 0:
        raise ValueError(f"budget: expected an integer number of pushes >= 0, got {budget}")
    config = config or TargetMpcConfig()
    target = check_target(model, target)
    q, model = _estimate(estimate_q, model)
    state = MpcState()
    history = []
    while True:
        plan = planner(
            model,
            q,
            target,
            state,
            config,
            budget_left=int(budget) - len(history),
            scene_points_W=None if scene_points is None else scene_points(),
        )
        if plan.status != "moving":
            break
        outcome = execute(plan.command)
        q_after, model = _estimate(estimate_q, model)
        _check_q(model, q_after, target)
        state = update_after_push(
            state, plan, q_after, config, observed=_was_observed(outcome, plan.joint)
        )
        history.append(
            PushRecord(
                plan=plan,
                q_before=dict(q),
                q_after=dict(q_after),
                in_range=_in_range(model, q_after, config),
            )
        )
        q = q_after
    return ManipulationResult(
        reached=plan.status == "reached",
        reason=plan.status,
        message=plan.message,
        target=dict(target),
        q_final=dict(q),
        errors=_errors(q, target),
        history=tuple(history),
        state=state,
    )


def manipulate(
    model_plant: TargetModel,
    estimate_q: Callable[[], Mapping[str, float]],
    execute: Callable[[PushCommand], None],
    target,
    *,
    budget: int = 20,
    config: TargetMpcConfig | None = None,
    scene_points: Callable[[], np.ndarray | None] | None = None,
) -> ManipulationResult:
    """Closed-loop MPC manipulation: plan -> execute -> re-estimate -> update, repeated.

    Args:
        model_plant: the discovered model (a :class:`TargetModel` around its plant).
        estimate_q: re-perceives and returns the joint configuration estimate (joint name ->
            rad or m), or ``(estimate, revised_model)`` when perception revised the model.
        execute: carries out one :class:`PushCommand` (returns when the push is over);
            it may return whether the pushed joint was re-perceived, as a bool or as
            :func:`planning.reperception.observe_change`'s details (joint name -> dict with
            ``observed``): a push not re-perceived counts as a stall and teaches nothing
            else (see :func:`update_after_push`).
        target: a target string or mapping (see :func:`check_target`).
        budget: the most pushes to make.
        config: the planner parameters.
        scene_points: None, or called before each plan for the scene's points now ((N, 3)
            world points, e.g. the depth points above the table, or None): contacts whose
            fingertip path would meet one of them first are avoided (see
            :func:`select_contact`).

    Returns:
        The :class:`ManipulationResult`; ``reason`` says whether the target was reached,
        the budget spent or the target found infeasible (and ``message`` why).

    Raises:
        ValueError: an invalid target, budget or estimate.
    """
    return _run_loop(
        model_plant, estimate_q, execute, target, budget, config, plan_push, scene_points
    )


def reactive_push(
    model_plant: TargetModel,
    estimate_q: Callable[[], Mapping[str, float]],
    execute: Callable[[PushCommand], None],
    target,
    *,
    budget: int = 20,
    config: TargetMpcConfig | None = None,
    scene_points: Callable[[], np.ndarray | None] | None = None,
) -> ManipulationResult:
    """The reactive baseline in the same closed loop as :func:`manipulate`.

    Each push: the same joint and contact choice as the MPC, a distance proportional to the
    joint error with a fixed gain (see :func:`reactive_plan`); no prediction, no efficiency
    estimate, no range constraint. Args, Returns and Raises as :func:`manipulate`.
    """

    def planner(model, q, target, state, config, *, budget_left, scene_points_W):
        return reactive_plan(
            model, q, target, config, budget_left=budget_left, scene_points_W=scene_points_W
        )

    return _run_loop(
        model_plant, estimate_q, execute, target, budget, config, planner, scene_points
    )
