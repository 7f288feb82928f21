"""Benchmark tables of the chapter-11 learning experiments, from ``ipm learn`` outputs.

Reads the ``summary.json`` files that ``ipm learn`` wrote under ``--root`` (one
folder per experiment: ``curve_<SPEC>`` for a learning curve, ``transfer_<...>``
for a transfer experiment) and prints two tables:

- learning curves: per structure, random and learned mean pushes over the first
  trial and over the last 10 trials, the learned/random ratio over the last 10
  trials (goal <= 0.5; thesis: 0.4-0.7), the thesis's numbers and the wall time
  per trial;
- transfer: per experiment, the learned planner without and with prior
  experience (the source structures, in order): mean pushes in the first trial
  and over the first 5 trials, and the first-trial gain 1 - with / without
  (goal >= 30%; thesis: about 30-50%).

With ``--results DIR`` it also writes ``DIR/learning_summary.json`` (the tables'
numbers, the protocol actually run and the mean curves) and copies each
experiment's ``learning_curve.png`` to ``DIR/learning_<experiment>.png``.
Never passes or fails on time. Usage::

    .venv/bin/python benchmarks/learning.py [--root out/learn] [--results benchmarks/results]
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path

import numpy as np

#: Thesis 11.4.2: (learned, random) pushes at convergence.
THESIS_CURVES = {
    "PRPRPRP": (8, 16),
    "RPRPRPR": (10, 15),
    "RRRRRRRR": (8, 20),
    "RRPRPRRPR": (10, 22),
}

#: Thesis 11.4.3: first-trial gain of the experienced robot.
THESIS_TRANSFER = {"PRPRP": 0.5, "RRRR": 0.5, "RRRRR": 0.3, "RRPRPRRPR": None}


def _load(root: Path) -> dict[str, dict]:
    out = {}
    for path in sorted(root.glob("*/summary.json")):
        with path.open() as f:
            out[path.parent.name] = json.load(f)
        trials = path.parent / "trials.csv"
        if trials.exists():
            with trials.open() as f:
                out[path.parent.name]["_rows"] = list(csv.DictReader(f))
    return out


def _last10(summary: dict, spec: str, planner: str) -> tuple[float, int, int]:
    """Median pushes over each run's last 10 trials, and unsolved / all of them."""
    rows = [r for r in summary.get("_rows", []) if r["planner"] == planner]
    if not rows:
        return float("nan"), 0, 0
    trials = summary[spec][planner]["trials"]
    late = [r for r in rows if int(r["trial"]) >= trials - min(10, trials)]
    pushes = [int(r["pushes"]) for r in late]
    unsolved = sum(r["solved"] != "True" for r in late)
    return float(np.median(pushes)), unsolved, len(late)


def curve_rows(summaries: dict[str, dict]) -> list[dict]:
    """One row per learning-curve experiment (folders named ``curve_*``)."""
    rows = []
    for name, summary in summaries.items():
        if not name.startswith("curve_"):
            continue
        meta = summary["_meta"]
        spec = meta["structure"]
        learned, rand = summary[spec]["learned"], summary[spec]["random"]
        thesis = THESIS_CURVES.get(spec)
        med_l, unsolved_l, n_l = _last10(summary, spec, "learned")
        med_r, unsolved_r, n_r = _last10(summary, spec, "random")
        rows.append(
            {
                "structure": spec,
                "perception": meta.get("perception", "whole"),
                "runs": meta["runs"],
                "trials": meta["trials"],
                "max_pushes": meta["max_pushes"],
                "random_first": rand["first_trial_mean_pushes"],
                "random_last10": rand["last10_mean_pushes"],
                "random_last10_std": rand["last10_std_pushes"],
                "learned_first": learned["first_trial_mean_pushes"],
                "learned_last10": learned["last10_mean_pushes"],
                "learned_last10_std": learned["last10_std_pushes"],
                "ratio_last10": learned["last10_mean_pushes"] / rand["last10_mean_pushes"],
                "learned_last10_median": med_l,
                "random_last10_median": med_r,
                "learned_last10_unsolved": f"{unsolved_l}/{n_l}",
                "random_last10_unsolved": f"{unsolved_r}/{n_r}",
                "solved_learned": learned["solved_share"],
                "solved_random": rand["solved_share"],
                "thesis_learned": None if thesis is None else thesis[0],
                "thesis_random": None if thesis is None else thesis[1],
                "s_per_trial_learned": learned["wall_time_per_trial_s"],
                "s_per_trial_random": rand["wall_time_per_trial_s"],
                "curve_learned": learned["curve_mean"],
                "curve_random": rand["curve_mean"],
            }
        )
    return rows


def transfer_rows(summaries: dict[str, dict]) -> list[dict]:
    """One row per transfer experiment (folders named ``transfer_*``)."""
    rows = []
    for name, summary in summaries.items():
        if not name.startswith("transfer_"):
            continue
        meta = summary["_meta"]
        spec = meta["structure"]
        without, with_prior = summary[spec]["learned"], summary[spec]["transfer"]
        first5 = min(5, len(without["curve_mean"]))
        rows.append(
            {
                "structure": spec,
                "sources": meta["transfer_from"],
                "runs": meta["runs"],
                "trials": meta["trials"],
                "without_first": without["first_trial_mean_pushes"],
                "with_first": with_prior["first_trial_mean_pushes"],
                "gain_first": 1.0
                - with_prior["first_trial_mean_pushes"] / without["first_trial_mean_pushes"],
                "without_first5": float(np.mean(without["curve_mean"][:first5])),
                "with_first5": float(np.mean(with_prior["curve_mean"][:first5])),
                "without_last10": without["last10_mean_pushes"],
                "with_last10": with_prior["last10_mean_pushes"],
                "random_first": summary[spec].get("random", {}).get("first_trial_mean_pushes"),
                "thesis_gain_first": THESIS_TRANSFER.get(spec),
                "curve_without": without["curve_mean"],
                "curve_with": with_prior["curve_mean"],
            }
        )
    return rows


def print_tables(curves: list[dict], transfers: list[dict]) -> None:
    print("Learning curves (mean pushes to the correct structure)")
    print(
        f"{'structure':>10} {'perception':>11} {'runs x trials':>13} {'random 1st':>10}"
        f" {'random L10':>10}"
        f" {'learned 1st':>11} {'learned L10':>11} {'L/R L10':>8} {'median L10 L/R':>14}"
        f" {'capped L10 L/R':>14} {'thesis L/R':>10} {'s/trial':>8}"
    )
    for r in curves:
        thesis = (
            "-" if r["thesis_learned"] is None else f"{r['thesis_learned']}/{r['thesis_random']}"
        )
        s = (r["s_per_trial_learned"] + r["s_per_trial_random"]) / 2
        print(
            f"{r['structure']:>10} {r['perception']:>11} {r['runs']:>6} x {r['trials']:<4}"
            f" {r['random_first']:10.1f} {r['random_last10']:10.1f}"
            f" {r['learned_first']:11.1f} {r['learned_last10']:11.1f}"
            f" {r['ratio_last10']:8.2f}"
            f" {r['learned_last10_median']:>6.1f} / {r['random_last10_median']:<5.1f}"
            f" {r['learned_last10_unsolved']:>6} / {r['random_last10_unsolved']:<5}"
            f" {thesis:>10} {s:8.2f}"
        )
    print()
    print("Transfer (learned planner, mean pushes; gain = 1 - with / without)")
    print(
        f"{'sources -> structure':>26} {'runs':>4} {'without 1st':>11} {'with 1st':>8}"
        f" {'gain 1st':>8} {'without 1-5':>11} {'with 1-5':>8} {'thesis gain':>11}"
    )
    for r in transfers:
        label = " -> ".join([*r["sources"], r["structure"]])
        thesis = "-" if r["thesis_gain_first"] is None else f"{r['thesis_gain_first']:.0%}"
        print(
            f"{label:>26} {r['runs']:>4} {r['without_first']:11.1f} {r['with_first']:8.1f}"
            f" {r['gain_first']:8.0%} {r['without_first5']:11.1f} {r['with_first5']:8.1f}"
            f" {thesis:>11}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=Path("out/learn"), help="ipm learn outputs")
    parser.add_argument("--results", type=Path, default=None, help="where to write the summary")
    args = parser.parse_args(argv)
    summaries = _load(args.root)
    if not summaries:
        raise SystemExit(f"--root: no */summary.json under {args.root}")
    curves, transfers = curve_rows(summaries), transfer_rows(summaries)
    print_tables(curves, transfers)
    if args.results is not None:
        args.results.mkdir(parents=True, exist_ok=True)
        protocol = {name: s["_meta"] for name, s in summaries.items()}
        for s in summaries.values():
            s.pop("_rows", None)
        out = {"protocol": protocol, "curves": curves, "transfer": transfers}
        (args.results / "learning_summary.json").write_text(json.dumps(out, indent=1))
        for name in summaries:
            png = args.root / name / "learning_curve.png"
            if png.exists():
                shutil.copyfile(png, args.results / f"learning_{name}.png")
        print(f"wrote {args.results / 'learning_summary.json'} and the PNGs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
