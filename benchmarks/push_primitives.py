"""Benchmark: the six push primitives on every movable link of every catalog object.

For each catalog object, each movable link (a body not welded to the world) and each of
the six primitives (aimed with the ground-truth collision geometry of the link), the
station with the push controller runs one interaction from the same initial state and
reports: the displacement of the link's own joint (the joint whose child it is: its
largest excursion during the interaction, sign kept, since a laptop screen or a sprung
stapler arm swings back after the push), the peak fingertip-object contact force (and
the controller phase it came in) against the command's cap, and success (the joint
moved >= 5 degrees or >= 2 cm; a free body: its translation or rotation). Prints one table
row per primitive and a summary per object: whether every movable link had at least one
successful primitive, and the worst force ratio over all its pushes (successful or
not); the goal is met when both hold: a success on every movable link and no push above
1.1 x the cap (:func:`object_summary`).

Never passes or fails on time. Usage::

    .venv/bin/python benchmarks/push_primitives.py [--objects scissors,laptop] [--actions ...]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from diagrams.demo import (
    build_push_diagram,
    execute_push,
    joint_displacements,
    joint_moved,
    link_points_W,
    object_points_W,
    pushed_joint,
    reset_push_diagram,
)
from diagrams.objects import object_names
from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
from planning.push_primitives import ACTIONS, PushPrimitiveConfig, push_primitive
from systems.push_controller import PushControllerConfig

#: A ready pose (degrees) with the fingertip pointing down above the workspace; shorter
#: approaches than the station's default posture.
READY_Q_DEG = tuple(float(np.degrees(q)) for q in PushControllerConfig().q_nominal)


#: The goal's force bound: the peak fingertip-object contact force of every push, as a
#: multiple of the command's cap (issue 2: "never exceeded by more than 10%").
MAX_FORCE_RATIO = 1.10


def object_summary(rows, *, max_force_ratio: float = MAX_FORCE_RATIO):
    """One object's summary from its result rows.

    Args:
        rows: the rows of :func:`benchmark_object` (``link``, ``success``, ``force``, ``cap``).
        max_force_ratio: the largest allowed peak force / cap.

    Returns:
        ``(links, worst, met)``: "successful links/links", the worst peak force / cap over
        all the rows, and whether the goal is met (every link has a success and no row is
        above ``max_force_ratio``).
    """
    links = {r["link"] for r in rows}
    ok_links = {r["link"] for r in rows if r["success"]}
    worst = max((r["force"] / r["cap"] for r in rows), default=0.0)
    met = len(ok_links) == len(links) and worst <= max_force_ratio
    return f"{len(ok_links)}/{len(links)}", worst, met


HEADER = [
    "object",
    "link",
    "joint",
    "action",
    "end",
    "moved",
    "peak F",
    "at",
    "cap",
    "ok",
    "wall s",
]
WIDTHS = [14, 22, 22, 10, 40, 20, 6, 8, 4, 3, 6]


def _row(cells, widths):
    return "  ".join(str(c).rjust(w) for c, w in zip(cells, widths, strict=True))


def _cells(r):
    return [
        r["object"],
        r["link"],
        r["joint"],
        r["action"],
        r["end"],
        r["moved"],
        f"{r['force']:.1f}",
        r["peak_phase"] or "-",
        f"{r['cap']:.0f}",
        "yes" if r["success"] else "no",
        f"{r['wall']:.1f}",
    ]


def _moving_joint(truth, body_name: str):
    """The joint a push on ``body_name`` moves: its own, or, for a body welded (a rigid
    joint) to another, the first non-rigid joint up the chain (a shelf's top board moves
    with the free shelf)."""
    joint = pushed_joint(truth, body_name)
    seen = set()
    while joint is not None and joint.type == "rigid" and joint.parent not in seen:
        seen.add(joint.parent)
        parent = pushed_joint(truth, joint.parent)
        if parent is None:
            break
        joint = parent
    return joint


def benchmark_object(
    name: str,
    actions,
    *,
    max_force: float,
    distance: float,
    timeout: float,
    first_success: bool = False,
    clearance: bool = True,
):
    """Runs every primitive on every movable link of one object; returns result rows.

    With ``first_success`` the primitives of a link stop at the first that succeeds.
    With ``clearance`` the controller gets the object's points (ground-truth geometry
    samples at the start of each push, standing in for its perceived point cloud, as
    the link points do for the primitive) and keeps its descent clear of them.
    """
    scenario = Scenario(
        objects=[ObjectPlacement(name=name)],
        # The camera plays no part here: tiny and slow, so that rendering costs little.
        camera=CameraConfig(width=32, height=24, fps=1.0),
        arm_q0_deg=list(READY_Q_DEG),
    )
    pd = build_push_diagram(scenario)
    default = pd.diagram.CreateDefaultContext()
    key = next(iter(pd.station.objects))
    obj, instances = pd.station.objects[key]
    truth = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
    config = PushPrimitiveConfig(max_force=max_force, distance=distance)
    rows = []
    for body in truth.movable_bodies():
        joint = _moving_joint(truth, body.name)
        for action in actions:
            reset_push_diagram(pd, default)
            points = link_points_W(pd.station, pd.plant_context, body.name)
            command = push_primitive(points, action, config=config)
            cloud = object_points_W(pd.station, pd.plant_context, key) if clearance else None
            wall = time.perf_counter()
            start = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
            largest: dict = {}

            def track(pd, start=start, largest=largest):
                # The largest excursion of every joint during the interaction: a laptop
                # screen or a sprung stapler arm swings back after the push.
                now = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
                for j, (unit, value) in joint_displacements(start, now).items():
                    if j not in largest or abs(value) > abs(largest[j][1]):
                        largest[j] = (unit, value)

            outcome = execute_push(pd, command, timeout=timeout, on_step=track, object_points=cloud)
            wall = time.perf_counter() - wall
            moved = largest or outcome.displacements[key]
            if joint is not None and joint.name in moved:
                unit, value = moved[joint.name]
                extra = moved.get(joint.name + ":rot")
                shown = f"{value:+.1f} {unit}" + (f", {extra[1]:.1f} deg" if extra else "")
                success = joint_moved(moved, joint.name)
            else:
                shown, success = "-", False
            rows.append(
                dict(
                    object=name,
                    link=body.name,
                    joint=joint.name if joint is not None else "-",
                    action=action,
                    end=outcome.phase if not outcome.status else outcome.status[:38],
                    moved=shown,
                    force=outcome.peak_force,
                    peak_phase=outcome.peak_phase,
                    cap=command.max_force,
                    success=success,
                    wall=wall,
                    sim=outcome.sim_time,
                )
            )
            print(_row(_cells(rows[-1]), WIDTHS), flush=True)
            if first_success and success:
                break
    return rows


def main(argv=None) -> int:
    """Runs the benchmark and prints the tables."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--objects", default="", help="comma-separated names (default: all)")
    parser.add_argument("--actions", default=",".join(ACTIONS), help="comma-separated primitives")
    parser.add_argument("--max-force", type=float, default=15.0, help="force cap, N")
    parser.add_argument("--distance", type=float, default=0.05, help="push distance, m")
    parser.add_argument("--timeout", type=float, default=20.0, help="sim time limit per push, s")
    parser.add_argument(
        "--first-success",
        action="store_true",
        help="stop trying primitives on a link once one succeeded (a shorter sweep)",
    )
    parser.add_argument(
        "--no-clearance",
        action="store_true",
        help="do not give the controller the object's points (descent planned blind)",
    )
    args = parser.parse_args(argv)
    names = [n for n in args.objects.split(",") if n] or object_names()
    actions = [a for a in args.actions.split(",") if a]
    all_rows = []
    summary = []
    print(_row(HEADER, WIDTHS))
    print(_row(["-" * w for w in WIDTHS], WIDTHS), flush=True)
    for name in names:
        rows = benchmark_object(
            name,
            actions,
            max_force=args.max_force,
            distance=args.distance,
            timeout=args.timeout,
            first_success=args.first_success,
            clearance=not args.no_clearance,
        )
        all_rows.extend(rows)
        frac, worst, met = object_summary(rows)
        summary.append((name, frac, f"{worst:.2f}", met))
        print(f"# {name}: {frac} links moved, worst peak/cap {worst:.2f}")
    print()
    header = ["object", "links with a success", "worst peak/cap", "goal met"]
    widths = [max(len(h), 12) for h in header]
    print(_row(header, widths))
    print(_row(["-" * w for w in widths], widths))
    for name, frac, worst, met in summary:
        print(_row([name, frac, worst, "yes" if met else "no"], widths))
    sim = sum(r["sim"] for r in all_rows)
    wall = sum(r["wall"] for r in all_rows)
    print(f"\n{len(all_rows)} pushes, {sim:.0f} s simulated in {wall:.0f} s wall")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
