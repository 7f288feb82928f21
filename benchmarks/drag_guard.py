"""Benchmark: the target MPC's drag guard on an analytic two-joint chain, many seeds fast.

The planar chain task (``benchmarks/tasks.py``) takes minutes per trial; this one well
under a second (the planner's QPs), with the planner (``planning.target_mpc.plan_push`` and
``update_after_push``) unchanged and the station replaced by a response the chain task
showed (session 15, ``benchmarks/results/tasks.md``):

- a push of commanded distance ``d`` moves its joint ``eta * max(d - free, 0) / gain``
  (the free travel ``free`` before contact; ``eta`` the efficiency past it, per joint and
  trial, and a +-10 % spread per push);
- it drags the other joint the other way by ``c`` times that motion (``c`` per joint and
  trial, +-10 % per push);
- the estimate after each push is the truth plus Gaussian noise (``--noise-deg``).

Both joints start at the top of their observed range [0, 30] deg (as after the task's
discovery pushes) and their targets are midway. A trial succeeds when both true joints
end within the tolerance (2 deg); a joint beyond its observed range plus margin (2 deg)
after any push is an overshoot, which the issue's goal allows never. Rows: the planner's
default configuration, session 14's drag constants (prior 0.5, safety 1.5) and the guard
switched off, each at each ``--budgets``. Never passes or fails on time. Usage::

    .venv/bin/python benchmarks/drag_guard.py [--trials 100] [--budgets 16,20,24]
        [--free-mm 4,8] [--efficiency 0.5,1.5] [--drag 0.45,0.8] [--noise-deg 0.1]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import format_table  # noqa: E402

UPPER = math.radians(30.0)


def chain_sdf(link_length: float = 0.16, upper: float = UPPER) -> str:
    """A fixed base and two links of ``link_length`` in series along +y on revolute joints
    about z at their ends (the task's chain "RR" with ``link_length`` 0.16; the link frames
    are the world's), each with the observed range [0, ``upper``] rad."""
    y0 = -0.2  # the first joint
    links, joints = [], []
    for k in (1, 2):
        start = y0 + (k - 1) * link_length
        links.append(
            f'<link name="body_{k}"><inertial><mass>{3 - k}</mass></inertial>'
            f'<collision name="link"><pose>0.5 {start + link_length / 2} 0.02 0 0 0</pose>'
            f"<geometry><box><size>0.04 {link_length} 0.04</size></box></geometry>"
            "</collision></link>"
        )
        joints.append(
            f'<joint name="{"ab"[k - 1]}" type="revolute"><parent>body_{k - 1}</parent>'
            f'<child>body_{k}</child><pose relative_to="body_{k}">0.5 {start} 0 0 0 0</pose>'
            f"<axis><xyz>0 0 1</xyz><limit><lower>0</lower><upper>{upper}</upper></limit>"
            "</axis></joint>"
        )
    base = (
        '<link name="body_0"><collision name="base">'
        f"<pose>0.5 {y0 - 0.03} 0.02 0 0 0</pose>"
        "<geometry><box><size>0.06 0.06 0.04</size></box></geometry></collision></link>"
        '<joint name="fix" type="fixed"><parent>world</parent><child>body_0</child></joint>'
    )
    return (
        '<?xml version="1.0"?><sdf version="1.9"><model name="chain">'
        + base
        + "".join(a + b for a, b in zip(links, joints, strict=True))
        + "</model></sdf>"
    )


def chain_model():
    """The planning model of :func:`chain_sdf`."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from planning.target_mpc import TargetModel

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    Parser(plant).AddModelsFromString(chain_sdf(), "sdf")
    plant.Finalize()
    return TargetModel(plant, scene_graph=scene_graph)


@dataclasses.dataclass(frozen=True)
class Physics:
    """The simulated response (see the module docstring); intervals are (low, high)."""

    free_m: tuple[float, float] = (0.004, 0.008)
    efficiency: tuple[float, float] = (0.5, 1.5)
    drag: tuple[float, float] = (0.45, 0.8)
    noise_rad: float = math.radians(0.1)


def run_trial(model, config, physics: Physics, seed: int, budget: int) -> dict:
    """One trial; returns success, overshoot (rad, >= 0), pushes and the stop reason."""
    from planning.target_mpc import MpcState, plan_push, update_after_push

    rng = np.random.default_rng(seed)
    names = list(model.joints)
    eta = {n: rng.uniform(*physics.efficiency) for n in names}
    free = {n: rng.uniform(*physics.free_m) for n in names}
    drag = {n: rng.uniform(*physics.drag) for n in names}
    q = {n: UPPER - math.radians(rng.uniform(0.0, 0.5)) for n in names}
    target = {n: 0.5 * UPPER for n in names}
    margin = config.margin("revolute")

    def observe():
        return {n: v + rng.normal(0.0, physics.noise_rad) for n, v in q.items()}

    state, estimate, over = MpcState(), observe(), 0.0
    while True:
        plan = plan_push(model, estimate, target, state, config, budget_left=budget - state.pushes)
        if plan.status != "moving":
            break
        joint = plan.joint
        gain = (plan.command.distance - plan.slack) / abs(plan.unit_motion)
        travel = max(plan.command.distance - free[joint], 0.0)
        motion = math.copysign(eta[joint] * rng.uniform(0.9, 1.1) * travel / gain, plan.unit_motion)
        q[joint] += motion
        for other in names:
            if other != joint:
                q[other] -= drag[joint] * rng.uniform(0.9, 1.1) * motion
        for v in q.values():
            over = max(over, v - (UPPER + margin), -margin - v)
        estimate = observe()
        state = update_after_push(state, plan, estimate, config)
    tol = config.tolerance("revolute")
    return dict(
        success=all(abs(q[n] - target[n]) <= tol for n in names),
        overshoot=max(over, 0.0),
        pushes=state.pushes,
        reason=plan.status,
    )


def _pair(parser, text: str, name: str, scale: float = 1.0) -> tuple[float, float]:
    """``LOW,HIGH`` times ``scale``; a bad value is the parser's error (exit status 2)."""
    try:
        lo, hi = (float(v) * scale for v in text.split(","))
    except ValueError:
        parser.error(f"{name}: expected LOW,HIGH, got {text!r}")
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
        parser.error(f"{name}: expected 0 <= LOW <= HIGH, got {text!r}")
    return lo, hi


def main(argv=None) -> int:
    """Prints the table (see the module docstring); returns 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--budgets", default="16,20,24", help="comma-separated push budgets")
    parser.add_argument("--free-mm", default="4,8", help="free travel before contact, mm")
    parser.add_argument("--efficiency", default="0.5,1.5", help="efficiency past contact")
    parser.add_argument("--drag", default="0.45,0.8", help="drag ratio (magnitude)")
    parser.add_argument("--noise-deg", type=float, default=0.1)
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error(f"--trials: expected >= 1, got {args.trials}")
    try:
        budgets = [int(b) for b in args.budgets.split(",") if b]
    except ValueError:
        parser.error(f"--budgets: expected integers, got {args.budgets!r}")
    if not budgets or min(budgets) < 1:
        parser.error(f"--budgets: expected integers >= 1, got {args.budgets!r}")
    if not (math.isfinite(args.noise_deg) and args.noise_deg >= 0):
        parser.error(f"--noise-deg: expected >= 0, got {args.noise_deg}")
    physics = Physics(
        free_m=_pair(parser, args.free_mm, "--free-mm", 1e-3),
        efficiency=_pair(parser, args.efficiency, "--efficiency"),
        drag=_pair(parser, args.drag, "--drag"),
        noise_rad=math.radians(args.noise_deg),
    )
    from planning.target_mpc import TargetMpcConfig

    model = chain_model()
    default = TargetMpcConfig()
    variants = {
        "default": default,
        "prior 0.5, safety 1.5": dataclasses.replace(default, drag_prior=0.5, drag_safety=1.5),
        "no drag guard": dataclasses.replace(default, drag_guard=False),
    }
    rows = []
    for name, config in variants.items():
        for budget in budgets:
            t0 = time.perf_counter()
            trials = [run_trial(model, config, physics, s, budget) for s in range(args.trials)]
            over = [t["overshoot"] for t in trials if t["overshoot"] > 0]
            reasons = {}
            for t in trials:
                reasons[t["reason"]] = reasons.get(t["reason"], 0) + 1
            rows.append(
                [
                    name,
                    budget,
                    f"{sum(t['success'] for t in trials)}/{len(trials)}",
                    len(over),
                    f"{math.degrees(max(over, default=0.0)):.2f}",
                    f"{np.mean([t['pushes'] for t in trials]):.1f}",
                    ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())),
                    f"{time.perf_counter() - t0:.1f}",
                ]
            )
    print(
        format_table(
            [
                "planner",
                "budget",
                "success",
                "overshooting trials",
                "max overshoot [deg]",
                "pushes",
                "stop reasons",
                "wall s",
            ],
            rows,
            title=(
                f"Drag guard on an analytic chain ({args.trials} trials; free travel "
                f"{args.free_mm} mm, efficiency {args.efficiency}, drag {args.drag}, "
                f"noise {args.noise_deg} deg)"
            ),
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
