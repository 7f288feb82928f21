"""ipm bench: batch evaluation of the whole system over the object catalog.

``ipm bench explore`` runs ``ipm explore`` (the full interactive-perception loop:
simulated pushes chosen by the baseline planner, perception, model updates) on catalog
objects, ``--seeds`` runs per object (seeds S .. S+K-1, S from ``--first-seed``, default 0),
on a local process pool by default (``--workers``: one process per CPU unless given; 1 = in
this process) or on an existing Dask cluster when ``--scheduler`` gives its address
(``pip install -e '.[cluster]'``), through :func:`diagrams.parallel.map_tasks`.
Each run is compared with the simulated object's ground truth (evaluation only: the loop
itself never reads it).

Writes into ``--out`` (atomically: staged beside it, moved in at the end, nothing partial
on a failure) ``summary.md`` (the table, with the date and machine in the header) and
``summary.json`` (schema ``ipm.bench``, version 1: the options, the machine, one entry per
run and one per object). Per object: runs with the right structure, true joints found with
the right type, the axis orientation error (degrees) and the revolute axis position error
(mm) of the joints found (medians over runs and joints), pushes used and wall time
(means). A run that raises is kept as a row with its error and counts as wrong.

Bad input (an unknown object, a non-positive ``--workers``/``--seeds``/``--pushes``, an
unreachable scheduler, an unwritable ``--out``) is reported as one line, exit code 2,
before any run (the scheduler is contacted first).

    ipm bench explore --objects laptop,drawers --seeds 2 --workers 2 --out out/bench
    ipm bench explore --scheduler tcp://10.0.0.5:8786 --seeds 10 --out out/bench
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import socket
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "BENCH_SCHEMA",
    "BENCH_VERSION",
    "ExploreTask",
    "add_arguments",
    "explore_task",
    "machine_info",
    "run",
    "summarize",
    "summary_markdown",
]

BENCH_SCHEMA = "ipm.bench"
BENCH_VERSION = 1

TARGETS = ("explore",)


@dataclass(frozen=True, kw_only=True)
class ExploreTask:
    """One explore run of the batch (picklable: it travels to the workers).

    Fields:
        object: catalog object name.
        seed: the run's seed (scenario, segmenter, planner).
        mode: "rgbd" or "monocular".
        pushes: push budget.
        stable: interactions without a model change that end the run.
        width, height: camera image size, px.
        fps: camera rate, frames per s.
        max_features: features tracked per push.
        distance: push distance past contact, m.
        progress: print a line per interaction (for runs in this process).
    """

    object: str
    seed: int = 0
    mode: str = "rgbd"
    pushes: int = 10
    stable: int = 3
    width: int = 640
    height: int = 480
    fps: float = 30.0
    max_features: int = 500
    distance: float = 0.05
    progress: bool = False


def _finite_or_none(x) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def explore_task(task: ExploreTask) -> dict[str, Any]:
    """Runs one explore and scores it against the ground truth.

    Args:
        task: what to run.

    Returns:
        A JSON-ready dict: the task's fields, ``host``, ``error`` (None, or the exception
        the run raised, as one line), ``model_ok``, ``structure_correct``,
        ``joints_right``/``joints_total`` (non-rigid true joints found with the right
        type), ``axis_error_deg`` and ``point_error_mm`` (lists over the joints found with
        the right type; the position only for revolute joints), ``joints`` (the report's
        ground-truth entries), ``unmoved_free_bodies`` (free bases no push moved,
        judged as fixed to the world: :func:`diagrams.report.unmoved_free_bodies`),
        ``pushes_used``, ``interactions``, ``stop_reason``,
        ``sim_time_s``, ``stage_times_s``, ``worst_analysis_s`` (wall) and
        ``worst_analysis_cpu_s`` (CPU time) of one interaction, ``wall_time_s`` and
        ``log`` (per interaction: action, link, phase, status, features, frames, bodies,
        the model's joints as [parent, child, type], simulated seconds, simulation and
        analysis wall and CPU seconds).
    """
    row: dict[str, Any] = dataclasses.asdict(task)
    row.pop("progress")
    row.update(
        host=socket.gethostname(),
        error=None,
        model_ok=False,
        structure_correct=False,
        joints_right=0,
        joints_total=0,
        axis_error_deg=[],
        point_error_mm=[],
        joints=[],
        unmoved_free_bodies=[],
        pushes_used=0,
        interactions=0,
        stop_reason="",
        sim_time_s=0.0,
        stage_times_s={},
        worst_analysis_s=0.0,
        worst_analysis_cpu_s=0.0,
        wall_time_s=0.0,
        log=[],
    )
    wall0 = time.perf_counter()
    try:
        _explore_and_score(task, row)
    except Exception as e:  # one bad run must not end the batch: it is a wrong row
        row["error"] = " ".join(f"{type(e).__name__}: {e}".split())
    row["wall_time_s"] = time.perf_counter() - wall0
    return row


def _explore_and_score(task: ExploreTask, row: dict) -> None:
    from diagrams.explore import explore_setup
    from diagrams.interactive_perception import build_interactive_perception
    from diagrams.report import (
        ground_truth_body_names,
        ground_truth_errors,
        unmoved_free_bodies,
    )

    _, scenario, config = explore_setup(
        task.object,
        mode=task.mode,
        pushes=task.pushes,
        stable=task.stable,
        seed=task.seed,
        width=task.width,
        height=task.height,
        fps=task.fps,
        max_features=task.max_features,
        distance=task.distance,
    )
    ip = build_interactive_perception(scenario, config=config)
    key = next(iter(ip.station.objects))
    catalog_obj, instances = ip.station.objects[key]
    plant_context = ip.station.plant.GetMyContextFromRoot(ip.context)
    truth = catalog_obj.ground_truth(ip.station.plant, plant_context, instances)
    truths = [truth]  # after each interaction too: which free bases a push moved

    def progress(rec) -> None:
        truths.append(catalog_obj.ground_truth(ip.station.plant, plant_context, instances))
        if not task.progress:
            return
        c = rec.command
        what = f"{c.action} on link {c.link}" if c is not None else "no push"
        print(
            f"    {task.object} seed {task.seed} #{rec.index + 1}: {what}: {rec.phase}; "
            f"{rec.tracks.num_features} features x {rec.tracks.num_frames} frames; joints "
            f"{[(j.parent, j.child, j.type) for j in rec.model.joints]}; analysis "
            f"{rec.times.analysis:.1f} s, simulation {rec.times.simulate:.1f} s",
            flush=True,
        )

    records = ip.run(on_interaction=progress)
    unmoved = unmoved_free_bodies(truths)
    gt = ground_truth_errors(
        ip.model, ground_truth_body_names(records, truth), truth, unmoved=unmoved
    )
    totals: dict[str, float] = {}
    for rec in records:
        for k, v in rec.times.as_dict().items():
            totals[k] = totals.get(k, 0.0) + float(v)
    row.update(
        model_ok=bool(ip.model.ok),
        structure_correct=bool(gt["structure_correct"]),
        joints_right=sum(1 for e in gt["joints"] if e["type_correct"]),
        joints_total=len(gt["joints"]),
        axis_error_deg=[
            v for e in gt["joints"] if (v := _finite_or_none(e["axis_error_deg"])) is not None
        ],
        point_error_mm=[
            1000.0 * v
            for e in gt["joints"]
            if (v := _finite_or_none(e["point_error_m"])) is not None
        ],
        joints=[
            {k: e[k] for k in ("name", "type", "discovered_type", "type_correct")}
            | {
                "axis_error_deg": _finite_or_none(e["axis_error_deg"]),
                "point_error_m": _finite_or_none(e["point_error_m"]),
            }
            for e in gt["joints"]
        ],
        unmoved_free_bodies=sorted(unmoved),
        pushes_used=ip.pushes_made,
        interactions=len(records),
        stop_reason=ip.stop_reason,
        sim_time_s=float(sum(r.sim_time for r in records)),
        stage_times_s=totals,
        worst_analysis_s=max((r.times.analysis for r in records), default=0.0),
        worst_analysis_cpu_s=max((r.times.analysis_cpu for r in records), default=0.0),
        log=[
            {
                "action": r.command.action if r.command is not None else None,
                "link": int(r.command.link) if r.command is not None else None,
                "phase": r.phase,
                "status": r.status,
                "moved": r.moved,
                "features": int(r.tracks.num_features),
                "frames": int(r.tracks.num_frames),
                "bodies": len(set(r.labels[r.labels >= 0].tolist())),
                "joints": [[int(j.parent), int(j.child), j.type] for j in r.model.joints],
                "sim_time_s": float(r.sim_time),
                "simulate_s": float(r.times.simulate),
                "simulate_cpu_s": float(r.times.simulate_cpu),
                "analysis_s": float(r.times.analysis),
                "analysis_cpu_s": float(r.times.analysis_cpu),
            }
            for r in records
        ],
    )


def _median(values) -> float | None:
    values = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return statistics.median(values) if values else None


def _mean(values) -> float | None:
    values = [float(v) for v in values]
    return statistics.fmean(values) if values else None


def summarize(rows: list[dict]) -> list[dict]:
    """Per-object aggregates of run rows (:func:`explore_task`), in first-seen order.

    Returns:
        One dict per object: ``object``, ``runs``, ``errors``, ``structure_correct``
        (runs), ``joints_right``/``joints_total`` (summed over runs),
        ``axis_error_deg``/``point_error_mm`` (medians over runs and joints found, None
        when none), ``pushes_used``/``wall_time_s`` (means).
    """
    by_object: dict[str, list[dict]] = {}
    for r in rows:
        by_object.setdefault(r["object"], []).append(r)
    out = []
    for name, rs in by_object.items():
        out.append(
            {
                "object": name,
                "runs": len(rs),
                "errors": sum(1 for r in rs if r["error"]),
                "structure_correct": sum(1 for r in rs if r["structure_correct"]),
                "joints_right": sum(r["joints_right"] for r in rs),
                "joints_total": sum(r["joints_total"] for r in rs),
                "axis_error_deg": _median(v for r in rs for v in r["axis_error_deg"]),
                "point_error_mm": _median(v for r in rs for v in r["point_error_mm"]),
                "pushes_used": _mean(r["pushes_used"] for r in rs),
                "wall_time_s": _mean(r["wall_time_s"] for r in rs),
            }
        )
    return out


def machine_info() -> dict[str, Any]:
    """The machine that ran the batch (the runs' own hosts are in their rows)."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
    }


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def summary_markdown(summary: dict) -> str:
    """The Markdown table of a ``summary.json`` dict (header: date, machine, options)."""
    m, o = summary["machine"], summary["options"]
    where = f"Dask scheduler {o['scheduler']}" if o["scheduler"] else f"{o['workers']} worker(s)"
    lines = [
        "# ipm bench explore",
        "",
        f"- date: {summary['date']}",
        f"- machine: {m['hostname']}, {m['cpu']} ({m['cpu_count']} CPUs), {m['platform']}, "
        f"Python {m['python']}",
        f"- runs: {len(summary['runs'])} (seeds {o.get('first_seed', 0)}.."
        f"{o.get('first_seed', 0) + o['seeds'] - 1} per object) on {where}; "
        f"mode {o['mode']}, camera {o['width']}x{o['height']} at {o['fps']:g} Hz, "
        f"{o['max_features']} features, at most {o['pushes']} pushes, stop after "
        f"{o['stable']} unchanged interactions",
        f"- total wall time: {summary['wall_time_s']:.0f} s",
        "",
        "| object | structure correct | joints right | axis error [deg] | "
        "position error [mm] | pushes used | wall time [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summary["objects"]:
        errors = f" ({s['errors']} failed)" if s["errors"] else ""
        lines.append(
            f"| {s['object']} | {s['structure_correct']}/{s['runs']}{errors} | "
            f"{s['joints_right']}/{s['joints_total']} | {_fmt(s['axis_error_deg'], '.2f')} | "
            f"{_fmt(s['point_error_mm'], '.1f')} | {_fmt(s['pushes_used'], '.1f')} | "
            f"{_fmt(s['wall_time_s'], '.0f')} |"
        )
    t = summary["totals"]
    lines += [
        f"| **all** | {t['structure_correct']}/{t['runs']} | "
        f"{t['joints_right']}/{t['joints_total']} | {_fmt(t['axis_error_deg'], '.2f')} | "
        f"{_fmt(t['point_error_mm'], '.1f')} | {_fmt(t['pushes_used'], '.1f')} | "
        f"{_fmt(t['wall_time_s'], '.0f')} |",
        "",
        "Axis and position errors: medians over the runs' joints found with the right type "
        "(position: revolute joints only); pushes and wall time: means per run. A free "
        "base that no push moved (by 1 cm or 5 deg) counts as fixed to the world: its "
        "joint to the table is not asked for, its joints to the other bodies are.",
        "",
        "## Runs",
        "",
        "| object | seed | structure | joints (true -> found) | pushes | stop | "
        "worst analysis wall (cpu) [s] | wall [s] | wall / simulated | cpu / simulated |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary["runs"]:
        joints = (
            ", ".join(
                f"{j['name']} {j['type'][0].upper()}->"
                + (j["discovered_type"][0].upper() if j["discovered_type"] else "-")
                + (f" {j['axis_error_deg']:.1f} deg" if j["axis_error_deg"] is not None else "")
                for j in r["joints"]
            )
            or "-"
        )
        if r.get("unmoved_free_bodies"):
            joints += f" (unmoved free base: {', '.join(r['unmoved_free_bodies'])})"
        stop = f"error: {r['error']}" if r["error"] else r["stop_reason"]
        st = r.get("stage_times_s") or {}
        cpu = float(st.get("simulate_cpu", 0.0)) + float(st.get("analysis_cpu", 0.0))
        lines.append(
            f"| {r['object']} | {r['seed']} | {'yes' if r['structure_correct'] else 'no'} | "
            f"{joints} | {r['pushes_used']} | {stop.replace('|', '/')} | "
            f"{r['worst_analysis_s']:.1f} ({r.get('worst_analysis_cpu_s', 0.0):.1f}) | "
            f"{r['wall_time_s']:.0f} | "
            + (f"{r['wall_time_s'] / r['sim_time_s']:.1f}" if r.get("sim_time_s") else "-")
            + " | "
            + (f"{cpu / r['sim_time_s']:.1f}" if r.get("sim_time_s") and cpu else "-")
            + " |"
        )
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the bench targets (``explore``) and their options to ``parser``."""
    targets = parser.add_subparsers(dest="target", metavar="TARGET", required=True)
    p = targets.add_parser(
        "explore",
        help="explore catalog objects and score them against the ground truth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--objects",
        nargs="+",
        default=None,
        help="catalog object names (space- or comma-separated); default: the whole catalog",
    )
    p.add_argument(
        "--seeds", type=int, default=1, help="runs per object, seeds S..S+K-1 (S: --first-seed)"
    )
    p.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="first seed S (default 0), to split one benchmark over several jobs",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local processes (default: one per CPU; 1 runs in this process)",
    )
    p.add_argument(
        "--scheduler", default=None, help="address of a running Dask scheduler (tcp://HOST:PORT)"
    )
    p.add_argument(
        "--connect-timeout", type=float, default=10.0, help="seconds to reach the scheduler"
    )
    p.add_argument("--out", default="bench_out", help="output folder")
    p.add_argument("--mode", choices=("rgbd", "monocular"), default="rgbd")
    p.add_argument("--pushes", type=int, default=10, help="push budget per run (default 10)")
    p.add_argument(
        "--stable", type=int, default=3, help="unchanged interactions that end a run (default 3)"
    )
    p.add_argument("--width", type=int, default=640, help="camera width, px")
    p.add_argument("--height", type=int, default=480, help="camera height, px")
    p.add_argument("--fps", type=float, default=30.0, help="camera rate, frames per s")
    p.add_argument("--max-features", type=int, default=500, help="features per push")
    p.add_argument("--distance", type=float, default=0.05, help="push distance past contact, m")


def _object_list(values: list[str] | None) -> list[str]:
    from diagrams.objects import object_names

    names = object_names()
    if values is None:
        return names
    wanted = [n.strip() for v in values for n in str(v).split(",") if n.strip()]
    if not wanted:
        raise ValueError("--objects: expected at least one catalog object name")
    unknown = [n for n in wanted if n not in names]
    if unknown:
        raise ValueError(
            f"--objects: unknown object(s) {', '.join(map(repr, unknown))}; "
            f"expected catalog names: {', '.join(names)}"
        )
    return list(dict.fromkeys(wanted))


def _check_args(args) -> None:
    if args.workers is None:
        args.workers = os.cpu_count() or 1
    for name in ("seeds", "workers", "pushes", "stable", "width", "height", "max_features"):
        v = getattr(args, name)
        if int(v) < 1:
            raise ValueError(f"--{name.replace('_', '-')}: expected >= 1, got {v}")
    if int(args.first_seed) < 0:
        raise ValueError(f"--first-seed: expected >= 0, got {args.first_seed}")
    for name in ("fps", "distance", "connect_timeout"):
        v = float(getattr(args, name))
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"--{name.replace('_', '-')}: expected a positive number, got {v}")


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}-", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def run(args: argparse.Namespace) -> int:
    """Runs ``ipm bench TARGET``.

    Returns:
        0 when every run finished (right or wrong), 1 when some run raised (kept in the
        summary as an error row).

    Raises:
        ValueError: bad options, an unknown object, an unreachable scheduler (exit 2).
        OSError: the output folder cannot be written (exit 2).
    """
    if args.target != "explore":
        raise ValueError(f"target: expected one of {TARGETS}, got {args.target!r}")
    from diagrams.explore import abort_out_dir, commit_out_dir, prepare_out_dir
    from diagrams.parallel import map_tasks

    _check_args(args)
    objects = _object_list(args.objects)
    tasks = [
        (
            ExploreTask(
                object=name,
                seed=seed,
                mode=args.mode,
                pushes=int(args.pushes),
                stable=int(args.stable),
                width=int(args.width),
                height=int(args.height),
                fps=float(args.fps),
                max_features=int(args.max_features),
                distance=float(args.distance),
                progress=args.scheduler is None and int(args.workers) == 1,
            ),
        )
        for name in objects
        for seed in range(int(args.first_seed), int(args.first_seed) + int(args.seeds))
    ]
    options = {
        "objects": objects,
        "seeds": int(args.seeds),
        "first_seed": int(args.first_seed),
        "workers": int(args.workers),
        "scheduler": args.scheduler,
        "mode": args.mode,
        "pushes": int(args.pushes),
        "stable": int(args.stable),
        "width": int(args.width),
        "height": int(args.height),
        "fps": float(args.fps),
        "max_features": int(args.max_features),
        "distance": float(args.distance),
    }
    out, staging, created = prepare_out_dir(args.out)
    try:
        where = (
            f"the Dask scheduler at {args.scheduler}"
            if args.scheduler
            else f"{min(int(args.workers), len(tasks))} local worker(s)"
        )
        print(f"ipm bench explore: {len(tasks)} run(s) on {where}", flush=True)
        date = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
        wall0 = time.perf_counter()

        def progress(i: int, row: dict) -> None:
            verdict = (
                "error: " + row["error"]
                if row["error"]
                else (
                    f"structure {'correct' if row['structure_correct'] else 'wrong'}, joints "
                    f"{row['joints_right']}/{row['joints_total']}, {row['pushes_used']} pushes"
                )
            )
            print(
                f"  {row['object']} seed {row['seed']}: {verdict} "
                f"({row['wall_time_s']:.0f} s on {row['host']})",
                flush=True,
            )

        rows = map_tasks(
            explore_task,
            tasks,
            workers=int(args.workers),
            scheduler=args.scheduler,
            connect_timeout_s=float(args.connect_timeout),
            on_result=progress,
        )
        per_object = summarize(rows)
        total = summarize([dict(r, object="all") for r in rows])[0]
        summary = {
            "schema": BENCH_SCHEMA,
            "version": BENCH_VERSION,
            "command": "bench explore",
            "date": date,
            "machine": machine_info(),
            "options": options,
            "wall_time_s": time.perf_counter() - wall0,
            "objects": per_object,
            "totals": total,
            "runs": rows,
        }
        markdown = summary_markdown(summary)
        _write_atomic(staging / "summary.json", json.dumps(summary, indent=1) + "\n")
        _write_atomic(staging / "summary.md", markdown)
        commit_out_dir(staging, out)
    except BaseException:
        abort_out_dir(staging, out, created)
        raise
    print(markdown, end="")
    print(f"summary: {out / 'summary.md'}, {out / 'summary.json'}")
    return 1 if any(r["error"] for r in rows) else 0
