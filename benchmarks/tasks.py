"""Benchmark of manipulation tasks: the target MPC vs the reactive baseline, closed loop with
perception, in the simulated station.

One trial (task, seed, planner), everything in the real station (default camera 640x480 at
a reduced 15 Hz: at 320x240 the LK features on thin links such as the 8 mm scissor blades
lag the motion and see about half of a push's joint change; 15 Hz halves the rendering and
tracked as well as 30 Hz on the scissors):

1. The object is placed at its catalog pose (with the task's parameters) and each of the
   task's joints set to a random initial value (seeded; scripted setup through the plant,
   evaluation only).
2. **Discovery**: one scripted push per task joint (skipped for a joint that the earlier
   pushes already moved 10 degrees or 2 cm and the model has), aimed with the ground truth (as the
   recordings are, :func:`diagrams.recording.aim_push`), is observed by the full perception
   chain (tracking, segmentation, rgbd shape and motion, kinematics;
   :meth:`InteractivePerception.run_interaction`); the model is the perceived
   ``KinematicModel`` turned into a planning model
   (:func:`planning.target_mpc.target_model_from_kinematic_model`). Exploring with the
   baseline planner instead (``ipm explore``) costs 5-10 pushes per trial and finds the
   right structure too rarely today; the scripted pushes isolate manipulation from the
   exploration policy. No model joint for one of the task's joints: the trial fails
   ("no model"). The estimate after the discovery is checked against its last view, as
   ``ipm manipulate`` does (:func:`diagrams.manipulate.reread_exploration`).
3. The task's true targets are put into the model's coordinates once, at the start
   (``q0 + s (target - q_true_now)``, ``s`` the sign between the discovered and the true
   axis): the only use of the truth before the loop, like a user saying "30 degrees more".
   A target outside the model's observed range would be refused, as ``ipm manipulate``
   refuses it: the model has not seen the joint go there. Then the joint gets another
   scripted discovery push toward the end of the range the target lies beyond (at most
   ``EXTRA_DISCOVERY`` of them), as a user would explore more; when the range still
   misses the target the trial fails ("outside range"). Sessions 18-19 counted three such
   trials (seed 3 of the office door, the stapler and the pliers) by the joint's true
   value, within the tolerance with no push made.
4. **Closed loop** (:func:`diagrams.manipulate.run_closed_loop`): plan with the discovered
   model (MPC or reactive), push with the PushController, re-perceive the joint changes from
   the features tracked during the push (:func:`planning.reperception.observe_change`),
   update, re-plan, until every target is reached (in the estimate), the budget is spent or
   the planner says infeasible. Planner ``diagram`` (not in the default list): the same
   MPC as a ``TargetConfigurationPlanner`` inside one diagram with the
   ``ConfigurationEstimator`` (:mod:`diagrams.manipulation_diagram`), in a second station
   of the same scenario started from the explored plant's state; the Python loop's
   contact shift to the first surface the depth points show is not made there. By
   default (``--park``, as ``ipm manipulate``) the arm goes back to its initial posture
   after each retract (discovery pushes too), so the camera sees each interaction's first
   and last frames unhidden and the re-perception also reads each push from them;
   ``--no-park`` holds the arm where the retract left it (the tools' ten-seed tables of
   sessions 10-13 were measured so; the default changed in session 16).

Scored against the truth: success (final TRUE error <= 2 degrees or 5 mm on every task
joint, in a trial whose manipulation ran: never "no model", "outside range" or "error"),
the final true error (of the worst joint), pushes used, wall time, and the largest
overshoot of a true joint value beyond the observed range plus the MPC's margin (degrees
or mm; should be 0).

    .venv/bin/python benchmarks/tasks.py --tasks office_door,laptop --seeds 10 --verbose

With ``--jsonl FILE`` each finished trial is appended to FILE as one JSON line; runs split
over processes (e.g. one per core, each with its own ``--tasks``) are merged into one table
with ``--summarize FILE ...``, which runs nothing.

Prints one line per trial and the table; never passes or fails on time. Timings depend on
the machine's load.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import format_table  # noqa: E402


@dataclass(frozen=True)
class TaskJoint:
    """One joint of a task: the true joint, its true target (None: midway between its
    initial value and its value after the discovery pushes), the range its initial value
    is drawn from, and the discovery push that shows it (rad or m)."""

    joint: str
    target: float | None
    initial: tuple[float, float]
    turn_deg: float = 30.0  #: a revolute discovery push turns the joint about this much
    distance: float = 0.15  #: a prismatic discovery push is this long, m


@dataclass(frozen=True)
class Task:
    """An object (catalog name and parameters) and the joints to put at their targets."""

    object: str
    joints: tuple[TaskJoint, ...]
    params: dict = dataclasses.field(default_factory=dict)
    budget: int = 8  #: manipulation pushes per trial (``--budget`` overrides)


#: The tasks. The crossing tools' joint is the angle between the links less the catalog
#: opening (scissors 45 deg, shears and pliers 40 deg), the stapler's (on its side, as the
#: thesis's) less its 15 deg opening. The initial ranges are such that the discovery push
#: (toward the farther joint limit) can show the joint at the target: a discovered model
#: only knows the range it has seen. The cupboard's slide is
#: lengthened from the catalog's 15 cm to 17.5 cm (its door then slides over the whole
#: left door) so that "slid by 15 cm" is inside the range the discovery push shows rather
#: than the end stop it pushes the door against. The planar
#: chain is "RR" with a 2 kg first link that holds its end on the table (welded, the chain
#: jams: see ``planar_chain``'s ``first_fixed``): two revolute joints, both given a target
#: midway along their discovery motion. Its budget is 20 pushes, 10 per joint: each push
#: on one link drags the other joint back by 0.5-0.8 of its own motion, and both joints
#: start at the top of their observed ranges, so the pushes must climb down in turns,
#: each as long as the other joint's room allows, and each only as much longer than the
#: pushes seen on its side as the drag guard's bound on its motion permits
#: (benchmarks/results/tasks.md, sessions 14 and 15).
TASKS: dict[str, Task] = {
    "scissors": Task("scissors", (TaskJoint("scissors_pivot", math.radians(45.0), (0.26, 0.52)),)),
    "shears": Task("shears", (TaskJoint("shears_pivot", math.radians(50.0), (0.35, 0.61)),)),
    "pliers": Task("pliers", (TaskJoint("pliers_pivot", math.radians(50.0), (0.35, 0.61)),)),
    "stapler": Task("stapler", (TaskJoint("stapler_hinge", math.radians(75.0), (0.79, 1.05)),)),
    "drawers": Task("drawers", (TaskJoint("drawer_top_slide", 0.10, (0.0, 0.03)),)),
    "office_door": Task(
        "office_door", (TaskJoint("door_hinge", math.radians(45.0), (0.26, 0.61)),)
    ),
    "laptop": Task(
        "laptop", (TaskJoint("laptop_hinge", math.radians(100.0), (1.83, 2.0), turn_deg=30.0),)
    ),
    "cupboard": Task(
        "cupboard",
        (TaskJoint("cupboard_slide", 0.15, (0.0, 0.01), distance=0.17),),
        params={"slide_travel": 0.175},
    ),
    "planar_chain": Task(
        "planar_chain",
        (
            TaskJoint("joint_0", None, (math.radians(-15.0), math.radians(15.0))),
            TaskJoint("joint_1", None, (math.radians(-15.0), math.radians(15.0))),
        ),
        params={"spec": "RR", "first_mass": 2.0, "link_length": 0.16},
        budget=20,
    ),
}

PLANNERS = ("mpc", "reactive")
#: Also accepted by ``--planners``: the MPC inside one Drake diagram closed on the camera.
ALL_PLANNERS = (*PLANNERS, "diagram")


def _shown(kind: str) -> float:
    """How far a joint must have moved in the discovery pushes so far, with a model joint
    for it, to skip its own push (rad or m): the planar chain's first push, across link 1,
    also bends its second joint 10-35 degrees, and a second push then turned the first
    joint 5 degrees more while the segmentation held link 1 with the still link 0
    (session 10), so the model lost those 5."""
    return math.radians(10.0) if kind == "revolute" else 0.02


def _kind(task: str) -> str:
    """The joint type of a task (prismatic tasks have targets in metres)."""
    return "prismatic" if task in ("drawers", "cupboard") else "revolute"


@dataclass
class Trial:
    """One trial's outcome (angles in degrees, lengths in mm in the printed table)."""

    task: str
    seed: int
    planner: str
    outcome: str  # reached / budget spent / infeasible / no model / outside range / error
    success: bool
    error: float | None  # final true error of the worst joint, rad or m
    pushes: int
    wall_s: float
    overshoot: float  # beyond observed range + margin, rad or m (>= 0)
    joint_type: str
    message: str = ""
    discovery_pushes: int = 0  #: the scripted discovery pushes made


#: A task joint whose target lies outside its observed range after the discovery gets at
#: most this many more discovery pushes.
EXTRA_DISCOVERY = 2

#: Outcomes of a trial whose manipulation did not run: never a success.
NOT_RUN = ("no model", "outside range", "error")


def _set_joint(ip, obj_key: str, joint: str, value: float) -> None:
    plant = ip.station.plant
    _, instances = ip.station.objects[obj_key]
    ctx = plant.GetMyContextFromRoot(ip.context)
    for m in instances:
        if plant.HasJointNamed(joint, m):
            j = plant.GetJointByName(joint, m)
            if j.type_name() == "revolute":
                j.set_angle(ctx, value)
            else:
                j.set_translation(ctx, value)
            return
    raise ValueError(f"joint: {joint!r} not in the scene")


def run_trial(
    task: str,
    seed: int,
    planner: str,
    *,
    width: int,
    height: int,
    fps: float,
    budget: int,
    max_features: int,
    verbose: bool = False,
    park: bool = True,
) -> Trial:
    """Runs one trial (see the module docstring)."""
    from diagrams.interactive_perception import ExploreConfig, build_interactive_perception
    from diagrams.manipulate import (
        initial_estimate,
        reread_exploration,
        run_closed_loop,
        true_joint_alignment,
    )
    from diagrams.recording import aim_push
    from diagrams.report import ground_truth_body_names
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
    from perception.tracking import TrackerConfig
    from planning.target_mpc import TargetMpcConfig, target_model_from_kinematic_model

    spec = TASKS[task]
    wall0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    q_init = {tj.joint: float(rng.uniform(*tj.initial)) for tj in spec.joints}
    ip = build_interactive_perception(
        Scenario(
            objects=[ObjectPlacement(name=spec.object, params=dict(spec.params))],
            camera=CameraConfig(width=width, height=height, fps=fps),
            random_seed=seed,
        ),
        config=ExploreConfig(
            seed=seed, tracker=TrackerConfig(max_features=max_features), park=park
        ),
    )
    key = next(iter(ip.station.objects))
    obj, instances = ip.station.objects[key]
    plant = ip.station.plant
    for name, value in q_init.items():
        _set_joint(ip, key, name, value)
    ip.simulator.AdvanceTo(ip.context.get_time() + 0.3)

    def truth():
        return obj.ground_truth(plant, plant.GetMyContextFromRoot(ip.context), instances)

    kinds = {truth().joint(tj.joint).type for tj in spec.joints}
    if len(kinds) != 1:
        raise ValueError(f"task {task!r}: its joints must be of one type, got {sorted(kinds)}")
    kind = kinds.pop()
    targets_true = {
        tj.joint: q_init[tj.joint] if tj.target is None else tj.target for tj in spec.joints
    }
    mpc = TargetMpcConfig()
    margin = mpc.margin(kind)

    discovered = {}  # "pushes": the discovery's, once it is over

    def done(outcome, message="", **kw):
        t = truth()
        errs = [target - float(t.joint(name).q) for name, target in targets_true.items()]
        err = max(errs, key=abs)
        return Trial(
            task=task,
            seed=seed,
            planner=planner,
            outcome=outcome,
            success=outcome not in NOT_RUN and all(abs(e) <= mpc.tolerance(kind) for e in errs),
            error=err,
            wall_s=time.perf_counter() - wall0,
            joint_type=kind,
            message=message,
            discovery_pushes=discovered.get("pushes", len(ip.records)),
            **{"pushes": 0, "overshoot": 0.0, **kw},
        )

    adapter = SimpleNamespace(
        station=ip.station, plant_context=plant.GetMyContextFromRoot(ip.context)
    )

    def aligned(reread=False):
        """(planning model, its configuration estimate, model joint -> (true joint, sign),
        model link -> true body) of the model perceived so far; ValueError when there is
        none. ``reread``: the estimate checked against the last view, as ``ipm manipulate``
        (:func:`diagrams.manipulate.reread_exploration`). Evaluation only."""
        if not ip.model.ok:
            raise ValueError(ip.model.message)
        model = target_model_from_kinematic_model(ip.model)
        q0 = initial_estimate(ip.model, model, ip.records[-1].tracks)
        if reread:
            _, model, q0, notes = reread_exploration(ip.model, model, q0, ip.records[-1])
            for note in notes if verbose else ():
                print(f"    discovery: {note}", flush=True)
        ids = ground_truth_body_names(ip.records, truth())
        links = {f"body_{i}": name for i, name in ids.items()}
        return model, q0, true_joint_alignment(model, q0, links, truth()), links

    def perceived():
        """The true joints the model has a joint for (the scripted discovery skips a push
        the model does not need)."""
        try:
            return {true for true, _ in aligned()[2].values()}
        except ValueError:
            return set()

    for tj in spec.joints:  # one scripted discovery push per joint not yet seen moving
        moved = abs(float(truth().joint(tj.joint).q) - q_init[tj.joint]) >= _shown(kind)
        if moved and ip.records and tj.joint in perceived():
            continue
        command, _, _ = aim_push(
            adapter, key, tj.joint, distance=tj.distance, max_turn_deg=tj.turn_deg
        )
        ip.run_interaction(command)
    for tj in spec.joints:
        if tj.target is None:  # midway along the joint's discovery motion
            targets_true[tj.joint] = 0.5 * (q_init[tj.joint] + float(truth().joint(tj.joint).q))
    for extra in range(EXTRA_DISCOVERY + 1):
        t_start = truth()
        try:
            model, q0, align, link_truth = aligned(reread=True)
        except ValueError as e:
            return done("no model", str(e))
        mine = {}  # true joint -> (model joint, sign)
        for name, (true_name, sign) in align.items():
            if true_name in targets_true and true_name not in mine:
                mine[true_name] = (name, sign)
        missing = [n for n in targets_true if n not in mine]
        if missing:
            found = {
                n: (j.type, link_truth.get(j.parent), link_truth.get(j.child))
                for n, j in model.joints.items()
            }
            return done("no model", f"no model joint is {missing}: {found}")
        q_true0 = {n: float(t_start.joint(n).q) for n in targets_true}
        target, outside = {}, None
        for true_name, (name, sign) in mine.items():
            target[name] = q0[name] + sign * (targets_true[true_name] - q_true0[true_name])
            info = model.joints[name]
            if outside is None and not info.lower <= target[name] <= info.upper:
                # The true joint's way toward the range's end beyond which the target lies.
                way = sign if target[name] > info.upper else -sign
                outside = (
                    true_name,
                    way,
                    (
                        f"{name} ({true_name}): target {target[name]:.3f} outside the observed "
                        f"[{info.lower:.3f}, {info.upper:.3f}]"
                    ),
                )
        if outside is None:
            break
        if extra == EXTRA_DISCOVERY:
            return done("outside range", outside[2])
        if verbose:
            print(f"    discovery: {outside[2]}: one more discovery push", flush=True)
        tj = next(tj for tj in spec.joints if tj.joint == outside[0])
        command, _, _ = aim_push(
            adapter,
            key,
            tj.joint,
            distance=tj.distance,
            max_turn_deg=tj.turn_deg,
            toward=float(np.sign(outside[1])),
        )
        ip.run_interaction(command)
    discovered["pushes"] = len(ip.records)
    if verbose:
        for true_name, (name, sign) in mine.items():
            info = model.joints[name]
            print(
                f"    discovery: {name} estimate {_fmt(q0[name], kind)} is {true_name} "
                f"{_fmt(q_true0[true_name], kind)} (sign {sign:+.0f}), observed range "
                f"[{_fmt(info.lower, kind)}, {_fmt(info.upper, kind)}], target "
                f"{_fmt(target[name], kind)}",
                flush=True,
            )

    def true_in_model():
        t = truth()
        return {
            name: q0[name] + sign * (float(t.joint(true_name).q) - q_true0[true_name])
            for true_name, (name, sign) in mine.items()
        }

    trace = []

    def on_push(log):
        before = trace[-1] if trace else {n: q0[n] for n in target}
        trace.append(true_in_model())
        if verbose:
            parts = []
            for name in target:
                d = log.details.get(name, {})
                parts.append(
                    f"{name} observed {_fmt(log.q_after[name] - log.q_before[name], kind)}, "
                    f"true {_fmt(trace[-1][name] - before[name], kind)} (features "
                    f"{d.get('features')}, inliers {d.get('inliers')})"
                )
            for body in model.floating_bodies:
                d = log.details.get(body, {})
                parts.append(
                    f"{body} (free) observed {d.get('observed')}, features {d.get('features')}"
                    f", inliers {d.get('inliers')}"
                )
            print(
                f"    push {len(trace)}: {log.record.phase} {log.record.status}; "
                + "; ".join(parts)
                + f"; {log.wall_s:.0f} s",
                flush=True,
            )

    if planner == "diagram":
        return _diagram_trial(
            ip, model, q0, target, budget, mpc, true_in_model, done, margin, verbose, kind
        )
    try:
        result, pushes = run_closed_loop(
            ip,
            model,
            q0,
            target,
            planner=planner,
            budget=budget,
            mpc_config=mpc,
            on_push=on_push,
        )
    except ValueError as e:
        return done("error", str(e), pushes=len(trace))
    over = 0.0
    for values in trace:
        for name, v in values.items():
            info = model.joints[name]
            over = max(over, v - (info.upper + margin), (info.lower - margin) - v)
    return done(result.reason, result.message, pushes=len(pushes), overshoot=max(over, 0.0))


def _diagram_trial(ip, model, q0, target, budget, mpc, true_in_model, done, margin, verbose, kind):
    """The manipulation of one trial in one diagram (planner ``diagram``).

    ``true_in_model`` reads the truth from ``ip``'s plant: the trial's truth is read here
    from the diagram's plant instead, through the same alignment (``q0``, signs).
    """
    from diagrams.manipulation_diagram import build_manipulation_diagram
    from systems.target_configuration_planner import TargetPlannerConfig

    src = ip.station.plant
    state = src.GetPositionsAndVelocities(src.GetMyContextFromRoot(ip.context))
    md = build_manipulation_diagram(
        ip.station.scenario,
        model,
        target,
        q0,
        config=ip.config,
        planner_config=TargetPlannerConfig(budget=budget, mpc=mpc),
        plant_state=state,
        known_points=ip.clearance_points(),
    )
    # The trial's truth functions read ip's plant context: point them at the diagram's.
    dst_context = md.station.plant.GetMyMutableContextFromRoot(md.context)
    trace, seen = [], [0]

    def on_step(md_):
        x = md.station.plant.GetPositionsAndVelocities(dst_context)
        src.SetPositionsAndVelocities(src.GetMyMutableContextFromRoot(ip.context), x)
        est_ctx = md.estimator.GetMyContextFromRoot(md.context)
        obs = md.estimator.GetOutputPort("observation").Eval(est_ctx)
        if obs is None or obs.interaction == seen[0]:
            return
        seen[0] = obs.interaction
        trace.append(true_in_model())
        if verbose:
            parts = [
                f"{n} observed {_fmt(obs.q_after[n] - obs.q_before[n], kind)}, true "
                f"{_fmt(trace[-1][n] - (trace[-2][n] if len(trace) > 1 else q0[n]), kind)}"
                for n in target
            ]
            print(
                f"    push {obs.interaction}: {obs.status} {obs.message}; " + "; ".join(parts),
                flush=True,
            )

    status = md.run(40.0 * (budget + 1), on_step=on_step)
    on_step(md)
    over = 0.0
    for values in trace:
        for name, v in values.items():
            info = model.joints[name]
            over = max(over, v - (info.upper + margin), (info.lower - margin) - v)
    outcome = status.status if status.status not in ("waiting", "moving") else "time out"
    return done(outcome, status.message, pushes=status.pushes, overshoot=max(over, 0.0))


def _fmt(value, kind):
    if value is None:
        return "-"
    return f"{math.degrees(value):.2f} deg" if kind == "revolute" else f"{value * 1000:.1f} mm"


def summary(trials: list[Trial]) -> str:
    """The table: one row per task and planner."""
    rows = []
    keys = []
    for t in trials:
        if (t.task, t.planner) not in keys:
            keys.append((t.task, t.planner))
    for task, planner in keys:
        ts = [t for t in trials if t.task == task and t.planner == planner]
        kind = ts[0].joint_type
        errs = [abs(t.error) for t in ts if t.error is not None]
        outcomes = {}
        for t in ts:
            outcomes[t.outcome] = outcomes.get(t.outcome, 0) + 1
        rows.append(
            [
                task,
                planner,
                len(ts),
                f"{sum(t.success for t in ts)}/{len(ts)}",
                _fmt(float(np.median(errs)), kind) if errs else "-",
                _fmt(float(np.max(errs)), kind) if errs else "-",
                f"{np.mean([t.pushes for t in ts]):.1f}",
                f"{np.mean([t.wall_s for t in ts]):.0f}",
                _fmt(max(t.overshoot for t in ts), kind),
                ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())),
            ]
        )
    return format_table(
        [
            "task",
            "planner",
            "trials",
            "success",
            "median |err|",
            "max |err|",
            "pushes",
            "wall s",
            "max overshoot",
            "stop reasons",
        ],
        rows,
        title="Manipulation tasks (final error from the simulator's truth)",
    )


def _append(path: Path | None, trial: Trial) -> None:
    """Appends ``trial`` to the ``--jsonl`` file (nothing when None)."""
    if path is not None:
        with path.open("a") as f:
            f.write(json.dumps(dataclasses.asdict(trial)) + "\n")


def main(argv=None) -> int:
    """Runs the benchmark (see the module docstring); returns 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=",".join(TASKS), help="comma-separated task names")
    parser.add_argument("--planners", default=",".join(PLANNERS))
    parser.add_argument("--seeds", type=int, default=10, help="seeds per task (0..N-1)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument(
        "--budget",
        type=int,
        default=None,
        help="manipulation pushes per trial (default: the task's, 8; the planar chain 20)",
    )
    parser.add_argument("--max-features", type=int, default=500)
    parser.add_argument(
        "--max-minutes",
        type=float,
        default=float("inf"),
        help="start no new trial after this many minutes",
    )
    parser.add_argument("--verbose", action="store_true", help="a line per push")
    parser.add_argument(
        "--park",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="after each retract the arm parks at its initial posture, out of the camera's "
        "view (ExploreConfig.park, the default of ipm manipulate; the loop then also reads "
        "each push from its first and last views); --no-park: the arm holds after the retract",
    )
    parser.add_argument(
        "--jsonl",
        type=Path,
        default=None,
        help="append each finished trial to this file as one JSON line (runs split over "
        "processes are merged with --summarize)",
    )
    parser.add_argument(
        "--summarize",
        type=Path,
        nargs="+",
        default=None,
        metavar="JSONL",
        help="run nothing: print the table of the trials in these --jsonl files",
    )
    args = parser.parse_args(argv)
    if args.summarize is not None:
        trials = []
        for path in args.summarize:
            try:
                lines = path.read_text().splitlines()
            except OSError as e:
                parser.error(f"--summarize: cannot read {str(path)!r}: {e.strerror}")
            trials += [Trial(**json.loads(line)) for line in lines if line.strip()]
        print(summary(trials))
        return 0
    tasks = [t for t in args.tasks.split(",") if t]
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        parser.error(f"--tasks: unknown {unknown}; known: {list(TASKS)}")
    planners = [p for p in args.planners.split(",") if p]
    if not planners or any(p not in ALL_PLANNERS for p in planners):
        parser.error(f"--planners: expected names from {list(ALL_PLANNERS)}, got {planners}")
    start = time.perf_counter()
    trials = []
    failed = {}
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for task in tasks:
            for planner in planners:
                if (time.perf_counter() - start) / 60 > args.max_minutes:
                    break
                known = failed.get((task, seed))
                if known is not None:
                    # The discovery push is deterministic: the other planner would fail the
                    # same way before its first push; not simulated again.
                    t = dataclasses.replace(known, planner=planner)
                    trials.append(t)
                    _append(args.jsonl, t)
                    print(f"{task} seed {seed} {planner}: {t.outcome} (same discovery)")
                    continue
                try:
                    t = run_trial(
                        task,
                        seed,
                        planner,
                        width=args.width,
                        height=args.height,
                        fps=args.fps,
                        budget=args.budget if args.budget is not None else TASKS[task].budget,
                        max_features=args.max_features,
                        verbose=args.verbose,
                        park=args.park,
                    )
                except Exception as e:  # noqa: BLE001 - a crashed trial is counted
                    t = Trial(
                        task=task,
                        seed=seed,
                        planner=planner,
                        outcome="error",
                        success=False,
                        error=None,
                        pushes=0,
                        wall_s=0.0,
                        overshoot=0.0,
                        joint_type=_kind(task),
                        message=repr(e)[:200],
                    )
                trials.append(t)
                _append(args.jsonl, t)
                if t.outcome in ("no model", "outside range"):
                    failed[(task, seed)] = t
                print(
                    f"{task} seed {seed} {planner}: {t.outcome}, error "
                    f"{_fmt(t.error, t.joint_type)}, {t.pushes} pushes, {t.wall_s:.0f} s"
                    + (f" ({t.message[:400]})" if t.message and not t.success else ""),
                    flush=True,
                )
    print()
    print(summary(trials))
    print(
        f"\n{len(trials)} trials, {args.width}x{args.height} at {args.fps:g} Hz, "
        f"{(time.perf_counter() - start) / 60:.1f} min"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
