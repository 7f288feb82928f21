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

``--render-costs`` instead measures what one frame costs: each image of the station's
camera rendered on its own (the ``RgbdSensor`` inside the ``camera0`` sub-diagram, its
port evaluated after the arm moved a little), with the object and in a scene with no
geometry at all (a bare SceneGraph with the same renderer): the floor under any real-time
factor the 30 Hz camera allows.

Never passes or fails on time. Usage::

    .venv/bin/python benchmarks/station_rtf.py [--object scissors] [--sim-time 10]
    .venv/bin/python benchmarks/station_rtf.py --render-costs
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from diagrams.demo import build_push_diagram, execute_push, link_points_W
from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
from planning.push_primitives import ACTIONS, push_primitive
from systems.push_controller import PushControllerConfig

#: The rows: (label, width, height, fps, label image mode, plant time step s or None for
#: the scenario's default). The camera holds only the images the station exports (no
#: 16-bit depth render since b4c1f20); the torque law runs at 250 Hz (the default).
VARIANTS = (
    ("station default: label sampled", 640, 480, 30.0, "sampled", None),
    ("label image on demand", 640, 480, 30.0, "on_demand", None),
    ("same, 160x120", 160, 120, 30.0, "on_demand", None),
    ("same, camera at 1 Hz", 640, 480, 1.0, "on_demand", None),
    ("on demand, plant step 4 ms (not default)", 640, 480, 30.0, "on_demand", 0.004),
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
    time_step: float | None = None,
) -> dict:
    """Runs pushes for ``sim_time`` simulated seconds; returns the timings.

    Args:
        name: catalog object.
        width, height, fps: the camera.
        sim_time: simulated seconds, s.
        label_image: ``CameraConfig.label_image`` ("sampled" or "on_demand").
        control_period: ``PushControllerConfig.control_period`` (None: the default), s.
        time_step: ``Scenario.time_step_s`` (None: the default), s.
    """
    config = (
        PushControllerConfig()
        if control_period is None
        else PushControllerConfig(control_period=control_period)
    )
    t_build = time.perf_counter()
    scenario = Scenario(
        objects=[ObjectPlacement(name=name)],
        camera=CameraConfig(width=width, height=height, fps=fps, label_image=label_image),
    )
    if time_step is not None:
        scenario.time_step_s = time_step
    pd = build_push_diagram(scenario, controller_config=config)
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


def _median_ms(fn, n: int) -> tuple[float, float]:
    """Median wall and CPU milliseconds of ``fn(i)`` over ``n`` calls (after one warm-up)."""
    fn(-1)
    wall, cpu = [], []
    for i in range(n):
        w0, c0 = time.perf_counter(), time.process_time()
        fn(i)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def render_costs(name: str, *, width: int, height: int, frames: int = 30) -> list[tuple]:
    """Per-frame render times of the station camera's images; returns table rows.

    Rows: (scene, image, wall ms, CPU ms). The station rows evaluate the ports of the
    ``RgbdSensor`` inside the ``camera0`` sub-diagram after moving the arm's first joint
    by 1 mrad (so that each evaluation renders anew); the empty-scene rows render
    through a SceneGraph that holds no geometry, with the station's renderer settings.
    """
    from pydrake.geometry import (
        ClippingRange,
        ColorRenderCamera,
        DepthRange,
        DepthRenderCamera,
        MakeRenderEngineVtk,
        RenderCameraCore,
        RenderEngineVtkParams,
        SceneGraph,
    )
    from pydrake.math import RigidTransform
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.sensors import CameraInfo

    from diagrams.station import MakeStation, camera_pose_from_look_at

    camera = CameraConfig(width=width, height=height, label_image="on_demand")
    station = MakeStation(Scenario(objects=[ObjectPlacement(name=name)], camera=camera))
    context = station.diagram.CreateDefaultContext()
    plant_context = station.plant.GetMyContextFromRoot(context)
    sensor = station.diagram.GetSubsystemByName(camera.name).GetSubsystemByName("rgbd_sensor")
    sensor_context = sensor.GetMyContextFromRoot(context)
    q0 = station.arm_q0()
    rows = []
    for image, port in (
        ("color", sensor.color_image_output_port()),
        ("depth 32F", sensor.depth_image_32F_output_port()),
        ("depth 16U", sensor.depth_image_16U_output_port()),
        ("label", sensor.label_image_output_port()),
    ):

        def render(i, port=port):
            q = q0.copy()
            q[0] += 1e-3 * (i + 2)
            station.plant.SetPositions(plant_context, station.arm, q)
            port.Eval(sensor_context)

        rows.append((f"station + {name}", image, *_median_ms(render, frames)))

    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    diagram = builder.Build()
    query = scene_graph.get_query_output_port().Eval(
        scene_graph.GetMyContextFromRoot(diagram.CreateDefaultContext())
    )
    info = CameraInfo(width=width, height=height, fov_y=float(np.deg2rad(camera.fov_y_deg)))
    core = RenderCameraCore("vtk", info, ClippingRange(0.05, 5.0), RigidTransform())
    color = ColorRenderCamera(core, show_window=False)
    depth = DepthRenderCamera(core, DepthRange(0.1, 3.0))
    X_WC = camera_pose_from_look_at(camera.position_m, camera.target_m)
    world = scene_graph.world_frame_id()
    for image, fn in (
        ("color", lambda i: query.RenderColorImage(color, world, X_WC)),
        ("depth 32F", lambda i: query.RenderDepthImage(depth, world, X_WC)),
        ("label", lambda i: query.RenderLabelImage(color, world, X_WC)),
    ):
        rows.append(("empty scene", image, *_median_ms(fn, frames)))
    return rows


def print_render_costs(name: str, width: int, height: int, fps: float) -> None:
    """Prints :func:`render_costs` with the seconds each image costs per simulated second."""
    header = ["scene", "image", "wall ms", "CPU ms", f"CPU s per sim s at {fps:g} Hz"]
    widths = [20, 9, 7, 6, 24]
    print(f"{width}x{height}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', '(unset)')}")
    print("  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    print("  ".join("-" * w for w in widths), flush=True)
    for scene, image, wall, cpu in render_costs(name, width=width, height=height):
        cells = [scene, image, f"{wall:.1f}", f"{cpu:.1f}", f"{cpu * fps / 1e3:.2f}"]
        print("  ".join(c.rjust(w) for c, w in zip(cells, widths, strict=True)), flush=True)


def main(argv=None) -> int:
    """Runs the benchmark and prints the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--object", default="scissors", help="catalog object")
    parser.add_argument("--sim-time", type=float, default=10.0, help="simulated seconds per run")
    parser.add_argument("--quick", action="store_true", help="only the 640x480 @ 30 Hz rows")
    parser.add_argument(
        "--render-costs", action="store_true", help="per-frame render times instead of the RTF"
    )
    args = parser.parse_args(argv)
    if args.render_costs:
        print_render_costs(args.object, 640, 480, 30.0)
        return 0
    rows = [v for v in VARIANTS if not args.quick or (v[1], v[3]) == (640, 30.0)]
    header = ["station", "camera", "sim s", "wall s", "RTF", "CPU s", "sim/CPU", "pushes", "peak N"]
    widths = [40, 18, 5, 6, 5, 6, 7, 6, 6]
    print("  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    print("  ".join("-" * w for w in widths), flush=True)
    for label, width, height, fps, label_image, time_step in rows:
        r = measure(
            args.object,
            width=width,
            height=height,
            fps=fps,
            sim_time=args.sim_time,
            label_image=label_image,
            time_step=time_step,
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
