"""ipm learn: learning curves of the relational planner vs random, with transfer (thesis ch. 11).

Each *run* is a sequence of ``--trials`` trials on a planar chain (``--structure``),
in the fast learning mode: the chain is simulated in Drake (pushes applied as
forces at a link point, no arm, no rendering), its feature tracks are perceived
by the planar skill, and a trial ends when the perceived structure is the true
one (the thesis's external observer) or at ``--max-pushes``. The learned planner
keeps its experience from trial to trial within a run; runs are independent
and go over a local process pool (``--workers``) or a Dask cluster
(``--scheduler``).

With ``--transfer-from S1 [S2 ...]`` a learned planner first gathers experience
on each source structure in turn (``--transfer-trials`` trials each) and is then
measured on the structure, next to one without prior experience.

Writes into ``--out``: ``trials.csv`` (one row per trial), ``summary.json`` (per
structure and planner: mean pushes over the first trial and over the last 10
trials, spread, wall time per trial) and ``learning_curve.png``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from diagrams.parallel import map_tasks

__all__ = ["add_arguments", "learning_run", "run", "summarize"]

PLANNERS = ("learned", "random", "transfer")
PERCEPTION = ("whole", "incremental")


def _spec(text: str) -> str:
    spec = text.strip().upper()
    if not spec or set(spec) - {"R", "P"}:
        raise argparse.ArgumentTypeError(
            f"expected a chain spec of R and P letters such as PRPRPRP, got {text!r}"
        )
    return spec


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _planners(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in PLANNERS]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated list of {', '.join(PLANNERS)}, got {text!r}"
        )
    return list(dict.fromkeys(names))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("--structure", type=_spec, required=True, help="chain spec, e.g. PRPRPRP")
    parser.add_argument(
        "--transfer-from",
        type=_spec,
        nargs="+",
        default=[],
        metavar="SPEC",
        help="source structures whose experience the planner gathers first, in order",
    )
    parser.add_argument("--trials", type=_positive, default=50, help="trials per run (50)")
    parser.add_argument("--runs", type=_positive, default=10, help="independent runs (10)")
    parser.add_argument(
        "--transfer-trials", type=_positive, default=None, help="trials per source (= --trials)"
    )
    parser.add_argument(
        "--planners",
        type=_planners,
        default=None,
        metavar="P[,P...]",
        help="planners to run, of learned, random, transfer "
        "(default: learned and random, and transfer with --transfer-from)",
    )
    parser.add_argument("--max-pushes", type=_positive, default=40, help="step cap per trial")
    parser.add_argument(
        "--push-background",
        action="store_true",
        help="planners may also push the background link (where the links not yet "
        "separated from the fixed base are perceived)",
    )
    parser.add_argument(
        "--perception",
        choices=PERCEPTION,
        default="whole",
        help="planar skill of the fast mode: 'whole' (analyze_planar of every frame of "
        "the trial after each push) or 'incremental' (IncrementalPlanar: bodies and "
        "joint evidence kept from push to push)",
    )
    parser.add_argument("--seed", type=int, default=0, help="base random seed")
    parser.add_argument("--workers", type=_positive, default=1, help="local processes")
    parser.add_argument("--scheduler", default=None, help="Dask scheduler address")
    parser.add_argument("--out", type=Path, required=True, help="output folder")


def learning_run(
    spec: str,
    planner: str,
    run_index: int,
    seed: int,
    trials: int,
    max_pushes: int,
    transfer_from: tuple[str, ...] = (),
    transfer_trials: int = 0,
    push_background: bool = False,
    perception: str = "whole",
) -> list[dict]:
    """One run: ``trials`` trials of ``planner`` on chain ``spec``; a row per trial.

    ``planner`` is "learned", "random" or "transfer" (learned, after
    ``transfer_trials`` trials on each structure of ``transfer_from``).
    ``push_background``: the planners may push the background link too.
    ``perception``: "whole" or "incremental" (see ``PlanarEnvironmentConfig.incremental``).
    """
    from diagrams.planar_learning import PlanarChainEnvironment, PlanarEnvironmentConfig
    from learning.experiments import RandomPolicy, RelationalPolicy, run_experiment

    if planner not in PLANNERS:
        raise ValueError(f"planner: expected one of {PLANNERS}, got {planner!r}")
    if perception not in PERCEPTION:
        raise ValueError(f"perception: expected one of {PERCEPTION}, got {perception!r}")
    config = PlanarEnvironmentConfig(incremental=perception == "incremental")
    rng = np.random.default_rng([seed, run_index, PLANNERS.index(planner)])
    if planner == "random":
        policy = RandomPolicy(include_background=push_background)
    else:
        policy = RelationalPolicy(include_background=push_background)
    if planner == "transfer":
        for source in transfer_from:
            run_experiment(
                PlanarChainEnvironment(source, config=config),
                policy,
                rng,
                trials=transfer_trials,
                max_pushes=max_pushes,
            )
    results = run_experiment(
        PlanarChainEnvironment(spec, config=config),
        policy,
        rng,
        trials=trials,
        max_pushes=max_pushes,
    )
    return [
        {
            "structure": spec,
            "planner": planner,
            "run": run_index,
            "trial": k,
            "pushes": r.pushes,
            "solved": r.solved,
            "wall_time_s": round(r.wall_time, 4),
            "final_state": r.states[-1],
        }
        for k, r in enumerate(results)
    ]


def summarize(rows: list[dict]) -> dict:
    """Per structure and planner: first-trial and last-10 mean pushes, spread, time."""
    out: dict = {}
    keys = sorted({(r["structure"], r["planner"]) for r in rows})
    for spec, planner in keys:
        sel = [r for r in rows if r["structure"] == spec and r["planner"] == planner]
        runs = sorted({r["run"] for r in sel})
        trials = max(r["trial"] for r in sel) + 1
        pushes = np.full((len(runs), trials), np.nan)
        for r in sel:
            pushes[runs.index(r["run"]), r["trial"]] = r["pushes"]
        last = pushes[:, -min(10, trials) :]
        out.setdefault(spec, {})[planner] = {
            "runs": len(runs),
            "trials": trials,
            "first_trial_mean_pushes": float(np.mean(pushes[:, 0])),
            "first_trial_std_pushes": float(np.std(pushes[:, 0])),
            "last10_mean_pushes": float(np.mean(last)),
            "last10_std_pushes": float(np.std(last)),
            "solved_share": float(np.mean([r["solved"] for r in sel])),
            "wall_time_per_trial_s": float(np.mean([r["wall_time_s"] for r in sel])),
            "curve_mean": [float(x) for x in np.mean(pushes, axis=0)],
            "curve_std": [float(x) for x in np.std(pushes, axis=0)],
        }
    return out


def _write_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _plot(summary: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(summary), figsize=(6 * len(summary), 4), squeeze=False)
    for ax, (spec, planners) in zip(axes[0], summary.items(), strict=True):
        for planner, s in planners.items():
            mean, std = np.array(s["curve_mean"]), np.array(s["curve_std"])
            x = np.arange(1, len(mean) + 1)
            ax.plot(x, mean, label=planner)
            ax.fill_between(x, mean - std, mean + std, alpha=0.2)
        ax.set_title(spec)
        ax.set_xlabel("trial")
        ax.set_ylabel("pushes to the correct structure")
        ax.legend()
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def run(args: argparse.Namespace) -> int:
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"--out: cannot create {out}: {e.strerror}") from e
    if not os.access(out, os.W_OK):
        raise OSError(f"--out: {out} is not writable")
    transfer_trials = args.transfer_trials or args.trials
    planners = getattr(args, "planners", None) or (
        ["learned", "random"] + (["transfer"] if args.transfer_from else [])
    )
    if "transfer" in planners and not args.transfer_from:
        raise ValueError("--planners: 'transfer' needs --transfer-from")
    tasks = [
        (
            args.structure,
            planner,
            k,
            args.seed,
            args.trials,
            args.max_pushes,
            tuple(args.transfer_from),
            transfer_trials,
            bool(getattr(args, "push_background", False)),
            getattr(args, "perception", "whole"),
        )
        for planner in planners
        for k in range(args.runs)
    ]
    start = time.perf_counter()
    results = map_tasks(
        learning_run,
        tasks,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=True,
        desc=f"learn {args.structure}",
    )
    rows = [row for rows in results for row in rows]
    summary = summarize(rows)
    summary["_meta"] = {
        "structure": args.structure,
        "transfer_from": list(args.transfer_from),
        "planners": list(planners),
        "push_background": bool(getattr(args, "push_background", False)),
        "perception": getattr(args, "perception", "whole"),
        "transfer_trials": transfer_trials if "transfer" in planners else 0,
        "trials": args.trials,
        "runs": args.runs,
        "max_pushes": args.max_pushes,
        "seed": args.seed,
        "wall_time_s": round(time.perf_counter() - start, 2),
    }
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    plot = _plot({k: v for k, v in summary.items() if not k.startswith("_")})
    _write_atomic(out / "trials.csv", buf.getvalue().encode())
    _write_atomic(out / "summary.json", json.dumps(summary, indent=1).encode())
    _write_atomic(out / "learning_curve.png", plot)
    print(f"{'planner':>9} {'first trial':>12} {'last 10':>9} {'solved':>7} {'s/trial':>8}")
    for planner, s in summary[args.structure].items():
        print(
            f"{planner:>9} {s['first_trial_mean_pushes']:12.1f} {s['last10_mean_pushes']:9.1f}"
            f" {s['solved_share']:7.0%} {s['wall_time_per_trial_s']:8.2f}"
        )
    print(f"wrote {out / 'trials.csv'}, {out / 'summary.json'}, {out / 'learning_curve.png'}")
    return 0
