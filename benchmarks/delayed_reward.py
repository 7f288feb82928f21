"""Benchmark: delayed reward on the latched door, one-step vs multi-step vs random.

The latched door (``diagrams.planar_learning.latched_door_environment``): a fixed
frame, a door hinged on it and a bolt sliding along it. The door swings only
once the bolt has slid 2 cm from where it started, and a push slides the bolt
about 1.4 cm: the push that discovers the bolt is rewarded, the second bolt
push that opens the latch earns nothing by itself, and only the door push
after it is rewarded again.

Policies, each over the same seeds, experience carried from trial to trial:

- random: a link (background included) and an action uniformly at random;
- one-step: the thesis's planner, discount 0, the thesis's relational state;
- one-step+cfg: discount 0 with the joint-configuration edge attribute (the
  richer state alone, without look-ahead);
- multi-step: discount ``--discount`` (0.8) with the joint-configuration attribute.

All policies may push the background link (the frame and the door are one
background link until the door has moved). A trial ends when the external
observer sees the true structure (frame -R- door, frame -P- bolt) or at the
step cap. Printed per policy: trials, mean pushes in the first ``--early``
trials and in the last ``--late`` trials, the share of all trials and of the
late trials that discovered the whole structure within the cap, and the wall
time. Never passes or fails on time. Usage::

    .venv/bin/python benchmarks/delayed_reward.py [--trials 12] [--max-pushes 30] [--seeds 0,1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    # Run as a script: the repository first, or benchmarks/learning.py would
    # shadow the learning package.
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from diagrams.planar_learning import latched_door_environment  # noqa: E402
from learning.experiments import RandomPolicy, RelationalPolicy, run_experiment  # noqa: E402
from learning.qfunction import QConfig  # noqa: E402
from learning.relational_state import joint_displacement_level  # noqa: E402


def format_table(header, rows, *, title: str = "") -> str:
    """A plain-text table, right-aligned columns, a rule under the header."""
    cells = [[str(c) for c in header]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return (title + "\n" if title else "") + "\n".join(lines)


def make_policy(name: str, discount: float):
    """A fresh policy by row name (see the module docstring)."""
    if name == "random":
        return RandomPolicy(include_background=True)
    if name == "one-step":
        return RelationalPolicy.with_config(QConfig(discount=0.0), include_background=True)
    if name == "one-step+cfg":
        return RelationalPolicy.with_config(
            QConfig(discount=0.0),
            include_background=True,
            joint_configuration=joint_displacement_level,
        )
    if name == "multi-step":
        return RelationalPolicy.with_config(
            QConfig(discount=discount),
            include_background=True,
            joint_configuration=joint_displacement_level,
        )
    raise ValueError(f"policy: unknown row {name!r}")


POLICIES = ("random", "one-step", "one-step+cfg", "multi-step")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=12)
    parser.add_argument("--max-pushes", type=int, default=30)
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--discount", type=float, default=0.8)
    parser.add_argument("--early", type=int, default=3)
    parser.add_argument("--late", type=int, default=4)
    parser.add_argument("--policies", default=",".join(POLICIES))
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    rows = []
    for name in args.policies.split(","):
        start = time.perf_counter()
        results = []
        for seed in seeds:
            env = latched_door_environment()
            policy = make_policy(name, args.discount)
            rng = np.random.default_rng(seed)
            runs = run_experiment(env, policy, rng, trials=args.trials, max_pushes=args.max_pushes)
            results.append(runs)
            print(f"{name} seed {seed}: pushes {[r.pushes for r in runs]}", flush=True)
        early = [r.pushes for runs in results for r in runs[: args.early]]
        late = [r for runs in results for r in runs[-args.late :]]
        every = [r for runs in results for r in runs]
        rows.append(
            [
                name,
                f"{len(seeds)}x{args.trials}",
                f"{np.mean(early):.1f}",
                f"{np.mean([r.pushes for r in late]):.1f}",
                f"{np.mean([r.solved for r in every]):.2f}",
                f"{np.mean([r.solved for r in late]):.2f}",
                f"{time.perf_counter() - start:.0f}",
            ]
        )
    print()
    print(
        format_table(
            [
                "policy",
                "trials",
                f"pushes first {args.early}",
                f"pushes last {args.late}",
                "solved all",
                f"solved last {args.late}",
                "wall s",
            ],
            rows,
            title=(
                f"Latched door, step cap {args.max_pushes}, discount {args.discount} "
                f"(multi-step), seeds {seeds}"
            ),
        )
    )


if __name__ == "__main__":
    main()
