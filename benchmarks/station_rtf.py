"""Benchmark: real-time factor of the station while the arm pushes an object.

The station (arm, table, a catalog object, the RGB-D camera rendering color, depth and
label images with RenderEngineVtk) with the push controller runs scripted pushes on one
movable link for a fixed simulated time. Real-time factor = simulated time / wall time
(goal >= 1.0 with the camera at 30 Hz, 640x480). For comparison the same run is repeated
with a smaller image and with the camera slowed to 1 Hz (almost no rendering), which
separates the cost of rendering from that of the physics and the controller. One row per
change (see ``VARIANTS``): the session-1 station first, then each speed-up added.

The CPU seconds of the process are printed too: on a shared, loaded machine sim/CPU is a
fairer estimate of the real-time factor the code would reach with a core to itself.

Never passes or fails on time. Usage::

    .venv/bin/python benchmarks/station_rtf.py [--object scissors] [--sim-time 10]
"""

from __future__ import annotations

import argparse
import time

from diagrams.demo import build_push_diagram, execute_push, link_points_W
from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
from planning.push_primitives import ACTIONS, push_primitive
from systems.push_controller import PushControllerConfig

#: The rows: (label, width, height, fps, label image mode, controller period s). The
#: first row is the session-1 station (label image rendered at every tick, torque law at
#: every plant step); each later row adds one change.
VARIANTS = (
    ("before: label sampled, torque every step", 640, 480, 30.0, "sampled", 0.0),
    ("+ torque law at 250 Hz (ZOH)", 640, 480, 30.0, "sampled", 0.004),
    ("+ label image on demand (default off)", 640, 480, 30.0, "on_demand", 0.004),
    ("same, 160x120", 160, 120, 30.0, "on_demand", 0.004),
    ("same, camera at 1 Hz", 640, 480, 1.0, "on_demand", 0.004),
)


def measure(
    name: str,
    *,
    width: int,
    height: int,
    fps: float,
    sim_time: float,
    label_image: str = "sampled",
    control_period: float | None = None,
) -> dict:
    """Runs pushes for ``sim_time`` simulated seconds; returns the timings.

    Args:
        name: catalog object.
        width, height, fps: the camera.
        sim_time: simulated seconds, s.
        label_image: ``CameraConfig.label_image`` ("sampled" or "on_demand").
        control_period: ``PushControllerConfig.control_period`` (None: the default), s.
    """
    config = (
        PushControllerConfig()
        if control_period is None
        else PushControllerConfig(control_period=control_period)
    )
    t_build = time.perf_counter()
    pd = build_push_diagram(
        Scenario(
            objects=[ObjectPlacement(name=name)],
            camera=CameraConfig(width=width, height=height, fps=fps, label_image=label_image),
        ),
        controller_config=config,
    )
    build = time.perf_counter() - t_build
    key = next(iter(pd.station.objects))
    obj, instances = pd.station.objects[key]
    truth = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
    link = next(
        (j.child for j in truth.joints if j.type in ("revolute", "prismatic")),
        truth.movable_bodies()[0].name,
    )
    pushes = 0
    peak = 0.0
    t0 = pd.context.get_time()
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    while pd.context.get_time() - t0 < sim_time - 1e-9:
        points = link_points_W(pd.station, pd.plant_context, link)
        command = push_primitive(points, ACTIONS[pushes % len(ACTIONS)])
        remaining = sim_time - (pd.context.get_time() - t0)
        outcome = execute_push(pd, command, timeout=remaining)
        peak = max(peak, outcome.peak_force)
        pushes += 1
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    sim = pd.context.get_time() - t0
    return dict(
        camera=f"{width}x{height} @ {fps:g} Hz",
        peak=peak,
        sim=sim,
        wall=wall,
        rtf=sim / wall,
        cpu=cpu,
        rtf_cpu=sim / cpu,
        build=build,
        pushes=pushes,
    )


def main(argv=None) -> int:
    """Runs the benchmark and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--object", default="scissors", help="catalog object")
    parser.add_argument("--sim-time", type=float, default=10.0, help="simulated seconds per run")
    parser.add_argument("--quick", action="store_true", help="only the 640x480 @ 30 Hz rows")
    args = parser.parse_args(argv)
    rows = [v for v in VARIANTS if not args.quick or (v[1], v[3]) == (640, 30.0)]
    header = ["station", "camera", "sim s", "wall s", "RTF", "CPU s", "sim/CPU", "pushes", "peak N"]
    widths = [40, 18, 5, 6, 5, 6, 7, 6, 6]
    print("  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    print("  ".join("-" * w for w in widths), flush=True)
    for label, width, height, fps, label_image, period in rows:
        r = measure(
            args.object,
            width=width,
            height=height,
            fps=fps,
            sim_time=args.sim_time,
            label_image=label_image,
            control_period=period,
        )
        cells = [
            label,
            r["camera"],
            f"{r['sim']:.1f}",
            f"{r['wall']:.1f}",
            f"{r['rtf']:.2f}",
            f"{r['cpu']:.1f}",
            f"{r['rtf_cpu']:.2f}",
            str(r["pushes"]),
            f"{r['peak']:.1f}",
        ]
        print("  ".join(c.rjust(w) for c, w in zip(cells, widths, strict=True)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
