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
3. **Re-perceive** the configuration (:func:`planning.reperception.observe_interaction`),
   over the approach's tracks and then the push's (the tracker restarts at the push phase;
   an approach can brush the object): the discovered model is registered to the features
   tracked from the first to the last frame of each window (features given to the link
   whose box holds them, then each joint's change fitted, parents before children). It
   measures each push's joint change from the camera only.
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

from planning.reperception import (
    CameraView,
    ReperceptionConfig,
    label_features,
    observe_change,
    observe_interaction,
    pushed_body,
)

__all__ = [
    "PushLog",
    "ReperceptionConfig",
    "add_arguments",
    "initial_estimate",
    "label_features",
    "link_truth_from_pushes",
    "load_target_model",
    "observe_change",
    "reread_exploration",
    "run",
    "run_closed_loop",
    "true_joint_alignment",
]

SCHEMA = "ipm.manipulate"
VERSION = 1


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


def initial_estimate(
    kinematic_model, target_model, last_tracks=None, config=None, *, tail_frames: int = 3
) -> dict:
    """The configuration estimate after exploring, in the discovered model's coordinates.

    A joint's value is the median of the last ``tail_frames`` finite values of its
    perceived coordinate ``q`` (relative to the first frame of the interaction that last
    revised it, which is where the model's geometry is), else 0: the last frame a body is
    seen in is often the one where the retracting arm begins to cover it, and its pose
    from the few features left can jump (the office door at tasks seed 2: the door frame's
    lintel "slid" 14.3 mm in that one frame after 0.2 mm before, which put the modelled
    leaf 13 mm off the real one, and the leaf's hinge read 0.11 deg short there; the median
    of three is within 0.01 deg of the truth). A floating link's pose is its perceived
    motion over the last interaction (:func:`observe_change` from the model's
    configuration), else the model's.

    Args:
        kinematic_model: the accumulated ``KinematicModel``.
        target_model: its :class:`~planning.target_mpc.TargetModel`.
        last_tracks: the last interaction's tracks (None: floating links at the model pose).
        config: the re-perception parameters.
        tail_frames: how many of a joint's last finite values the median is taken over
            (1: the last value).

    Returns:
        Joint name -> rad or m, floating body name -> (4, 4) ``X_WB``.

    Raises:
        ValueError: ``tail_frames`` is not an integer >= 1.
    """
    if isinstance(tail_frames, bool) or int(tail_frames) != tail_frames or tail_frames < 1:
        raise ValueError(f"tail_frames: expected an integer >= 1, got {tail_frames!r}")
    from perception.object_model import joint_name

    q = target_model.model_configuration()
    if last_tracks is not None and target_model.floating_bodies:
        moved, _, _ = observe_change(target_model, q, last_tracks, config)
        for body in target_model.floating_bodies:
            q[body] = moved[body]
    for j in kinematic_model.joints:
        name = joint_name(j.parent, j.child)
        if name in q and j.q is not None and np.any(np.isfinite(j.q)):
            q[name] = float(np.median(j.q[np.isfinite(j.q)][-int(tail_frames) :]))
    return q


def reread_exploration(
    kinematic_model,
    target_model,
    q0: dict,
    record,
    config=None,
    *,
    disagreement_m: float = 0.01,
    disagreement_deg: float = 4.0,
):
    """The estimate after exploring, checked against the last interaction's end view.

    :func:`initial_estimate` reads a joint from the tail of its perceived coordinate, which
    stops where the shape-and-motion estimate lost the link's pose; the features may still
    have been tracked long after (cupboard seed 6 with the park: the door's coordinate was
    finite in 43 of the push's 190 frames and read 46.7 mm, its features tracked to the end,
    and the door had slid 169.6 mm; the plan then put the modelled door 128 mm from the
    real one and pushed it 108 mm beyond its range). The last interaction is read again as
    the closed loop reads each push (:func:`planning.reperception.observe_interaction`,
    from the model's configuration at its start to the parked arm's last view), for the
    joints that interaction revised (their coordinate covers its frames, from 0 where the
    model's geometry is; floating links at the model's pose). Where that reading is from
    the last view (``read`` "span"), differs from the estimate by more than
    ``disagreement_m`` or ``disagreement_deg`` (about twice a task's tolerance: the two
    readings agree within a millimetre or a few tenths of a degree otherwise) and goes
    beyond the coordinate's farthest tracked value, the same way (or the coordinate never
    moved by that much), it replaces the estimate, and the joint's observed range grows
    to include it (the view saw the joint there).

    Args:
        kinematic_model: the accumulated ``KinematicModel``.
        target_model: its :class:`~planning.target_mpc.TargetModel`.
        q0: :func:`initial_estimate`'s estimate.
        record: the last ``InteractionRecord`` (its ``tracks``, ``approach_tracks``,
            ``last_rgb``, ``last_depth``, ``last_arm``, ``command``), or None.
        config: the re-perception parameters.
        disagreement_m, disagreement_deg: see above (> 0).

    Returns:
        ``(kinematic_model, target_model, q, notes)``: the models (new ones where a range
        grew), the estimate and one line per joint replaced.

    Raises:
        ValueError: a disagreement that is not a positive number.
    """
    from perception.object_model import joint_name
    from planning.target_mpc import target_model_from_kinematic_model

    for name, value in (("disagreement_m", disagreement_m), ("disagreement_deg", disagreement_deg)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name}: expected a positive number, got {value}")
    q = dict(q0)
    if record is None or getattr(record, "last_depth", None) is None:
        return kinematic_model, target_model, q, []
    tracks, approach = record.tracks, getattr(record, "approach_tracks", None)
    if tracks is None or approach is None or tracks.num_frames < 2:
        return kinematic_model, target_model, q, []
    revised = {
        joint_name(j.parent, j.child): j
        for j in kinematic_model.joints
        if j.q is not None
        and len(j.q) == tracks.num_frames
        and joint_name(j.parent, j.child) in target_model.joints
    }
    if not revised:
        return kinematic_model, target_model, q, []
    # The configuration at the interaction's start, where the model's geometry is: the
    # revised joints at 0 and the floating links at the model's pose. The estimate's
    # floating links are at their pose after the push (drawers seeds 2 and 3: the drawer
    # floated, the cabinet hung from it, and with the drawer 140 mm out the cabinet's
    # reading from 0 was -137 mm for +140).
    start = target_model.model_configuration()
    before = {**q, **{name: start[name] for name in [*revised, *target_model.floating_bodies]}}
    command = getattr(record, "command", None)
    link = int(getattr(command, "link", -1)) if command is not None else -1
    view = CameraView(record.last_rgb, record.last_depth, record.last_arm)
    again, details, _ = observe_interaction(
        target_model,
        before,
        approach,
        tracks,
        config,
        pushed=pushed_body(target_model, link) if link >= 0 else None,
        final_view=view,
    )
    notes, grown = [], {}
    for name, joint in revised.items():
        d = details.get(name, {})
        if not (d.get("observed") and d.get("read") == "span"):
            continue
        value = float(again[name])
        limit = disagreement_m if joint.type == "prismatic" else math.radians(disagreement_deg)
        if abs(value - float(q[name])) <= limit:
            continue
        # The coordinate's farthest tracked value: a view that reads the joint short of
        # it, or the other way, contradicts what the tracking saw (the reading's search
        # reaches 8 cm or 25 deg from the windows' estimate: drawers seed 3 read 74 mm
        # of a 146 mm discovery slide; a joint's 17 mm read -47 mm from 8 features).
        tracked = np.asarray(joint.q, dtype=float)
        tracked = tracked[np.isfinite(tracked)]
        reach = float(tracked[np.argmax(np.abs(tracked))]) if len(tracked) else 0.0
        if abs(reach) > limit and not (value * reach > 0 and abs(value) > abs(reach)):
            continue
        unit, scale = ("mm", 1000.0) if joint.type == "prismatic" else ("deg", 180.0 / math.pi)
        notes.append(
            f"{name}: the last view reads {value * scale:.1f} {unit} where the tracked "
            f"coordinate stopped at {float(q[name]) * scale:.1f} {unit} "
            f"({d.get('found_again')} features found again)"
        )
        q[name] = value
        lo, hi = (float(v) for v in joint.q_range)
        if not lo <= value <= hi:
            grown[id(joint)] = np.array([min(lo, value), max(hi, value)])
    if grown:
        joints = tuple(
            dataclasses.replace(j, q_range=grown[id(j)]) if id(j) in grown else j
            for j in kinematic_model.joints
        )
        kinematic_model = dataclasses.replace(kinematic_model, joints=joints)
        target_model = target_model_from_kinematic_model(kinematic_model)
    return kinematic_model, target_model, q, notes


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

    def _slides(self, command) -> bool:
        """Whether the push moves a prismatic joint's child (see ``touch_look_forward_m``)."""
        body = pushed_body(self.model, command.link)
        return any(
            info.child == body and info.type == "prismatic" for info in self.model.joints.values()
        )

    def execute(self, command) -> dict:
        from planning.target_mpc import first_touch

        wall0 = time.perf_counter()
        cloud = self.ip.clearance_points()
        if (
            cloud is not None
            and max(self.config.touch_look_ahead_m, self.config.touch_look_forward_m) > 0
        ):
            # The push distance counts from where the fingertip first touches: a handle
            # standing out of the link's box would otherwise make the push that much longer
            # (and a face behind the box's, that much shorter).
            tip = self.ip.config.controller.fingertip_radius
            command = first_touch(
                command,
                cloud,
                radius=tip + self.config.touch_margin_m,
                look_ahead=self.config.touch_look_ahead_m,
                look_forward=self.config.touch_look_forward_m if self._slides(command) else 0.0,
            )
        model_points = None
        if self.config.model_clearance_m > 0:
            self.model.set_configuration(self.q)
            model_points = self.model.surface_points_W(self.config.model_clearance_m)
        record = self.ip.run_interaction(command, extra_object_points=model_points)
        view = None
        parked = bool(getattr(self.ip.config, "park", False))
        if parked and getattr(record, "last_depth", None) is not None:
            # Only a parked arm leaves both ends of the interaction unhidden; held after
            # the retract it covers the pushed link there too, and the last view's reading
            # was worse than the windows' (scissors in one diagram: 2.9 deg off).
            view = CameraView(record.last_rgb, record.last_depth, record.last_arm)
        q_after, details, labels = observe_interaction(
            self.model,
            self.q,
            getattr(record, "approach_tracks", None),
            record.tracks,
            self.config,
            pushed=pushed_body(self.model, command.link),
            final_view=view,
        )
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
        return details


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
        model,
        loop.estimate,
        loop.execute,
        target,
        budget=budget,
        config=mpc_config,
        # The depth points now: contacts whose fingertip path meets a handle or another
        # surface before the contact are avoided (TargetMpcConfig.path_look_ahead).
        scene_points=ip.clearance_points,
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
    parser.add_argument(
        "--park",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="after each retract the arm parks at its initial posture, out of the camera's "
        "view, and each push is also re-perceived from its first and last views "
        "(default: on)",
    )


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
        park=bool(getattr(args, "park", True)),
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
        last = ip.records[-1] if ip.records else None
        q0 = initial_estimate(ip.model, model, None if last is None else last.tracks)
        _, model, q0, notes = reread_exploration(ip.model, model, q0, last)
        for note in notes:
            print(f"  explore: {note}", flush=True)
        target = _check_target(model, text)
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
