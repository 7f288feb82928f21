"""ipm demo: scripted pushes on one link of a catalog object in the simulated station.

Builds the station (arm, table, the chosen catalog object, the RGB-D camera) with the
force-limited :class:`~systems.push_controller.PushController`, then runs a scripted
sequence of the six push/pull primitives on one movable link. The pushes are aimed
with ground truth (the link's collision geometry): this is a demonstration of the
station and the controller, not of perception. Prints a table of how far each object
joint moved and the peak fingertip-object contact force of each push, and saves camera
frames (PNG) and a Meshcat replay (``replay.html``) in ``--out``.

The helpers here (:func:`build_push_diagram`, :func:`link_points_W`,
:func:`execute_push`, :func:`joint_displacements`) are reused by the benchmarks.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Capsule, Cylinder, Ellipsoid, Role, Sphere
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus

from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
from diagrams.station import MakeStation, Station, save_meshcat_replay
from perception.evidence import PushCommand
from planning.push_primitives import ACTIONS, PushPrimitiveConfig, push_primitive
from systems.push_controller import Phase, PushController, PushControllerConfig

__all__ = [
    "PushDiagram",
    "PushOutcome",
    "add_arguments",
    "build_push_diagram",
    "contact_force_on",
    "execute_push",
    "joint_displacements",
    "link_points_W",
    "object_points_W",
    "main",
    "pushed_joint",
    "reset_push_diagram",
    "run",
]

DEFAULT_ACTIONS = ("push_minor", "pull_minor", "push_diag")


@dataclass
class PushDiagram:
    """The station, the controller and a simulator, ready to run pushes.

    Attributes:
        station: the built station.
        controller: the push controller in the diagram.
        diagram: the outer diagram (station + controller); inputs "command" and
            "object_points" (the controller's) are exported.
        simulator: its simulator (initialized).
        context: the root context.
        arm_bodies: body indices of the arm.
        object_bodies: body indices of every catalog object.
        peak_force: the largest fingertip-object contact force since the last reset, N.
        peak_phase: the controller's phase name when that force was reached.
    """

    station: Station
    controller: PushController
    diagram: object
    simulator: Simulator
    context: object
    arm_bodies: frozenset
    object_bodies: frozenset
    peak_force: float = 0.0
    peak_phase: str = ""

    @property
    def plant_context(self):
        """The station plant's context inside the root context."""
        return self.station.plant.GetMyContextFromRoot(self.context)

    def output(self, name: str):
        """Evaluates an output port of the controller (e.g. "phase_name", "status")."""
        ctx = self.controller.GetMyContextFromRoot(self.context)
        return self.controller.GetOutputPort(name).Eval(ctx)

    def station_output(self, name: str):
        """Evaluates an exported output port of the station (e.g. "camera0.rgb_image")."""
        ctx = self.station.diagram.GetMyContextFromRoot(self.context)
        return self.station.diagram.GetOutputPort(name).Eval(ctx)


def reset_push_diagram(pd: PushDiagram, default_context) -> None:
    """Puts ``pd`` back to ``default_context`` (time, state, parameters) with no command.

    The command input is cleared *before* the simulator re-initializes: the controller's
    initialization event would otherwise take the command still fixed on the input for a
    new one and run it again.

    Args:
        pd: the push diagram.
        default_context: a context of ``pd.diagram`` to copy (e.g. its default context).
    """
    pd.diagram.GetInputPort("command").FixValue(pd.context, None)
    pd.diagram.GetInputPort("object_points").FixValue(pd.context, None)
    pd.context.SetTimeStateAndParametersFrom(default_context)
    pd.simulator.Initialize()


def contact_force_on(contact_results, bodies_a, bodies_b, geometry_body=None) -> float:
    """Norm of the total contact force between two sets of bodies.

    Point contacts are matched by body index; hydroelastic contacts by geometry, through
    ``geometry_body`` (a map from ``GeometryId`` to body index; without it they are skipped).

    Args:
        contact_results: a Drake ``ContactResults``.
        bodies_a, bodies_b: sets of ``int`` body indices.
        geometry_body: dict GeometryId -> int body index, for hydroelastic contacts.

    Returns:
        |sum of the contact forces on ``bodies_b`` from ``bodies_a``|, N (0 without contact).
    """
    total = np.zeros(3)
    for i in range(contact_results.num_point_pair_contacts()):
        info = contact_results.point_pair_contact_info(i)
        a, b = int(info.bodyA_index()), int(info.bodyB_index())
        f = np.asarray(info.contact_force())  # on B, from A, world frame
        if a in bodies_a and b in bodies_b:
            total += f
        elif b in bodies_a and a in bodies_b:
            total -= f
    if geometry_body is not None:
        for i in range(contact_results.num_hydroelastic_contacts()):
            info = contact_results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            a = geometry_body.get(surface.id_M())
            b = geometry_body.get(surface.id_N())
            f = np.asarray(info.F_Ac_W().translational())  # on A (geometry M's body)
            if a in bodies_a and b in bodies_b:
                total -= f
            elif b in bodies_a and a in bodies_b:
                total += f
    return float(np.linalg.norm(total))


def build_push_diagram(
    scenario: Scenario,
    *,
    meshcat=None,
    controller_config: PushControllerConfig | None = None,
) -> PushDiagram:
    """Builds the station with a push controller and an initialized simulator.

    Args:
        scenario: the station scenario.
        meshcat: a Meshcat to visualize into (and record), or None.
        controller_config: the controller parameters.

    Returns:
        The :class:`PushDiagram`; its simulator records the peak arm-object contact force
        at every step (``peak_force``, reset it before each push).

    Raises:
        ValueError: from :func:`~diagrams.station.MakeStation` for a bad scenario.
    """
    station = MakeStation(scenario, meshcat=meshcat)
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    controller = builder.AddSystem(
        PushController(station.plant, station.arm, config=controller_config)
    )
    controller.set_name("push_controller")
    builder.Connect(
        station.diagram.GetOutputPort("arm.state"), controller.GetInputPort("arm.state")
    )
    builder.Connect(controller.GetOutputPort("torque"), station.diagram.GetInputPort("arm.torque"))
    builder.ExportInput(controller.GetInputPort("command"), "command")
    builder.ExportInput(controller.GetInputPort("object_points"), "object_points")
    diagram = builder.Build()
    diagram.set_name("push_station")
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant = station.plant
    arm_bodies = frozenset(int(b) for b in plant.GetBodyIndices(station.arm))
    object_bodies = frozenset(
        int(b)
        for _, instances in station.objects.values()
        for m in instances
        for b in plant.GetBodyIndices(m)
    )
    result = PushDiagram(
        station=station,
        controller=controller,
        diagram=diagram,
        simulator=simulator,
        context=context,
        arm_bodies=arm_bodies,
        object_bodies=object_bodies,
    )
    diagram.GetInputPort("command").FixValue(context, None)
    diagram.GetInputPort("object_points").FixValue(context, None)
    inspector = station.scene_graph.model_inspector()
    geometry_body = {
        gid: int(plant.GetBodyFromFrameId(inspector.GetFrameId(gid)).index())
        for gid in inspector.GetAllGeometryIds()
        if plant.GetBodyFromFrameId(inspector.GetFrameId(gid)) is not None
    }
    contact_port = station.diagram.GetOutputPort("plant.contact_results")
    station_context = station.diagram.GetMyContextFromRoot(context)
    controller_context = controller.GetMyContextFromRoot(context)
    phase_port = controller.GetOutputPort("phase_name")

    def monitor(root_context):
        force = contact_force_on(
            contact_port.Eval(station_context),
            result.arm_bodies,
            result.object_bodies,
            geometry_body,
        )
        if force > result.peak_force:
            result.peak_force = force
            result.peak_phase = phase_port.Eval(controller_context)
            if (
                result.peak_phase == "approach"
                and controller.get_state(controller_context).descending
            ):
                result.peak_phase = "descent"
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)
    simulator.Initialize()
    return result


def _box_points(size, spacing):
    axes = [np.linspace(-s / 2, s / 2, max(2, int(np.ceil(s / spacing)) + 1)) for s in size]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on_surface = np.any(np.isclose(np.abs(grid), np.asarray(size) / 2), axis=1)
    return grid[on_surface]


def _shape_points(shape, spacing) -> np.ndarray | None:
    if isinstance(shape, Box):
        return _box_points((shape.width(), shape.depth(), shape.height()), spacing)
    if isinstance(shape, Cylinder | Capsule):
        r, length = shape.radius(), shape.length()
        n = max(8, int(np.ceil(2 * np.pi * r / spacing)))
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        zs = np.linspace(-length / 2, length / 2, max(2, int(np.ceil(length / spacing)) + 1))
        ring = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        return np.array([[x, y, z] for z in zs for x, y in ring])
    if isinstance(shape, Sphere | Ellipsoid):
        radii = (
            (shape.radius(),) * 3
            if isinstance(shape, Sphere)
            else (shape.a(), shape.b(), shape.c())
        )
        u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.linspace(0, np.pi, 9))
        return np.stack(
            [
                radii[0] * np.cos(u) * np.sin(v),
                radii[1] * np.sin(u) * np.sin(v),
                radii[2] * np.cos(v),
            ],
            axis=-1,
        ).reshape(-1, 3)
    return None


def link_points_W(station: Station, plant_context, body_name: str, *, spacing: float = 0.005):
    """Ground-truth surface points of one body's collision geometry, world frame.

    Only for the scripted demo and the benchmarks (perception never calls this).

    Args:
        station: the station.
        plant_context: the plant's context (the configuration to read).
        body_name: the body's name.
        spacing: grid spacing of the samples, m.

    Returns:
        (N, 3) points, m.

    Raises:
        ValueError: no such body, or no box/cylinder/capsule/sphere/ellipsoid geometry on it.
    """
    plant = station.plant
    if not plant.HasBodyNamed(body_name):
        raise ValueError(f"body_name: no body named {body_name!r} in the station")
    body = plant.GetBodyByName(body_name)
    inspector = station.scene_graph.model_inspector()
    frame_id = plant.GetBodyFrameIdOrThrow(body.index())
    X_WB = plant.EvalBodyPoseInWorld(plant_context, body)
    points = []
    for role in (Role.kProximity, Role.kIllustration):
        for gid in inspector.GetGeometries(frame_id, role):
            local = _shape_points(inspector.GetShape(gid), spacing)
            if local is not None:
                X_WG = X_WB @ inspector.GetPoseInFrame(gid)
                points.append((X_WG.rotation().matrix() @ local.T).T + X_WG.translation())
        if points:
            break
    if not points:
        raise ValueError(f"body_name: {body_name!r} has no primitive geometry to aim at")
    return np.vstack(points)


def object_points_W(station: Station, plant_context, key: str, *, spacing: float = 0.01):
    """Ground-truth surface points of every body of one placed object, world frame.

    A stand-in for the object's perceived point cloud (the controller's
    ``object_points`` input) in the scripted demo and the benchmarks only.

    Args:
        station: the station.
        plant_context: the plant's context (the configuration to read).
        key: the object's key in ``station.objects``.
        spacing: grid spacing of the samples, m.

    Returns:
        (N, 3) points, m (bodies without primitive geometry are left out).

    Raises:
        ValueError: no object with that key.
    """
    if key not in station.objects:
        raise ValueError(f"key: expected one of {sorted(station.objects)}, got {key!r}")
    plant = station.plant
    points = [np.zeros((0, 3))]
    for instance in station.objects[key][1]:
        for index in plant.GetBodyIndices(instance):
            try:
                points.append(
                    link_points_W(
                        station, plant_context, plant.get_body(index).name(), spacing=spacing
                    )
                )
            except ValueError:
                continue  # no primitive geometry to sample
    return np.vstack(points)


def pushed_joint(ground_truth, body_name: str):
    """The ground-truth joint whose child is ``body_name`` (the one a push on it moves)."""
    for joint in ground_truth.joints:
        if joint.child == body_name:
            return joint
    return None


def joint_displacements(before, after) -> dict[str, tuple[str, float]]:
    """How far each joint of an object moved between two ground truths.

    Args:
        before, after: :class:`~diagrams.objects.ObjectGroundTruth` of one object.

    Returns:
        joint name -> (unit, amount): "deg" for revolute, "mm" for prismatic, and for a
        free ("disconnected") body "mm" of translation of its child body (its rotation
        is reported under the name + ":rot" in "deg"). Rigid joints are left out.
    """
    out = {}
    for j0 in before.joints:
        j1 = after.joint(j0.name)
        if j0.type == "revolute":
            out[j0.name] = ("deg", float(np.degrees(j1.q - j0.q)))
        elif j0.type == "prismatic":
            out[j0.name] = ("mm", float(1000 * (j1.q - j0.q)))
        elif j0.type == "disconnected":
            X0 = before.body(j0.child).X_WB
            X1 = after.body(j0.child).X_WB
            out[j0.name] = ("mm", float(1000 * np.linalg.norm(X1[:3, 3] - X0[:3, 3])))
            R = X1[:3, :3] @ X0[:3, :3].T
            angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
            out[j0.name + ":rot"] = ("deg", float(angle))
    return out


def joint_moved(displacement: dict, joint_name: str, *, deg: float = 5.0, mm: float = 20.0):
    """True if ``joint_name`` moved at least ``deg`` degrees or ``mm`` millimetres."""
    moved = False
    for name in (joint_name, joint_name + ":rot"):
        if name in displacement:
            unit, value = displacement[name]
            moved |= abs(value) >= (deg if unit == "deg" else mm)
    return moved


@dataclass
class PushOutcome:
    """The result of one executed push.

    Attributes:
        command: the command sent.
        phase: the controller's final phase name ("done", "rejected", or the phase at timeout).
        status: the controller's status (why it was rejected or cut short; empty if fine).
        peak_force: the largest fingertip-object contact force during the push, N.
        peak_phase: the controller phase at that force ("approach" (the joint-space move),
            "descent", "push", "retract", ...).
        sim_time: simulated time the push took, s.
        displacements: see :func:`joint_displacements` (per object).
    """

    command: PushCommand
    phase: str
    status: str
    peak_force: float
    sim_time: float
    peak_phase: str = ""
    displacements: dict = field(default_factory=dict)


def _ground_truths(pd: PushDiagram) -> dict:
    plant_context = pd.plant_context
    return {
        key: obj.ground_truth(pd.station.plant, plant_context, instances)
        for key, (obj, instances) in pd.station.objects.items()
    }


def execute_push(
    pd: PushDiagram,
    command: PushCommand,
    *,
    timeout: float = 20.0,
    step: float = 0.05,
    on_step=None,
    object_points=None,
) -> PushOutcome:
    """Sends one command and simulates until the controller is done (or a timeout).

    Args:
        pd: the push diagram.
        command: the push.
        timeout: the most simulated time to spend, s.
        step: the simulation chunk between checks, s.
        on_step: optional callback ``f(pd)`` after each chunk (e.g. to save frames).
        object_points: (N, 3) points of the object in the world frame (m) for the
            controller's descent clearance (see ``PushController``'s ``object_points``
            input), or None to plan the descent blind.

    Returns:
        The :class:`PushOutcome`.
    """
    before = _ground_truths(pd)
    pd.peak_force = 0.0
    pd.peak_phase = ""
    pd.diagram.GetInputPort("object_points").FixValue(pd.context, object_points)
    pd.diagram.GetInputPort("command").FixValue(pd.context, command)
    t0 = pd.context.get_time()
    phase = pd.output("phase_name")
    while pd.context.get_time() - t0 < timeout:
        pd.simulator.AdvanceTo(pd.context.get_time() + step)
        if on_step is not None:
            on_step(pd)
        phase = pd.output("phase_name")
        if phase in (Phase.DONE.name.lower(), Phase.REJECTED.name.lower()) and (
            pd.context.get_time() - t0 > 2 * pd.controller.config.update_period
        ):
            break
    after = _ground_truths(pd)
    return PushOutcome(
        command=command,
        phase=phase,
        status=pd.output("status"),
        peak_force=pd.peak_force,
        peak_phase=pd.peak_phase,
        sim_time=pd.context.get_time() - t0,
        displacements={k: joint_displacements(before[k], after[k]) for k in before},
    )


def _movable_link(ground_truth, name: str | None) -> str:
    if name:
        names = [b.name for b in ground_truth.movable_bodies()]
        if name not in names:
            raise ValueError(f"--link: expected one of the movable bodies {names}, got {name!r}")
        return name
    # The child of the first one-dof joint (a revolute/prismatic link), else any movable body.
    for joint in ground_truth.joints:
        if joint.type in ("revolute", "prismatic"):
            return joint.child
    movable = ground_truth.movable_bodies()
    if not movable:
        raise ValueError(f"--link: object {ground_truth.name!r} has no movable body")
    return movable[0].name


def _save_png(pd: PushDiagram, path: Path) -> None:
    import cv2

    image = pd.station_output(f"{pd.station.camera.name}.rgb_image")
    rgba = np.asarray(image.data).reshape(image.height(), image.width(), 4)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)):
        raise OSError(f"could not write {path}")


def _format_table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the demo's options to ``parser``."""
    parser.add_argument("--object", default="scissors", help="catalog object (default scissors)")
    parser.add_argument("--link", default=None, help="body to push (default: a movable link)")
    parser.add_argument(
        "--actions",
        default=",".join(DEFAULT_ACTIONS),
        help=f"comma-separated primitives from {', '.join(ACTIONS)}",
    )
    parser.add_argument("--pushes", type=int, default=None, help="number of pushes (cycles)")
    parser.add_argument("--distance", type=float, default=0.05, help="push distance, m")
    parser.add_argument("--max-force", type=float, default=15.0, help="force cap, N")
    parser.add_argument("--width", type=int, default=640, help="camera width, px")
    parser.add_argument("--height", type=int, default=480, help="camera height, px")
    parser.add_argument("--out", default="demo_out", help="output folder (PNG frames, replay)")
    parser.add_argument("--no-meshcat", action="store_true", help="skip the Meshcat replay")
    parser.add_argument("--timeout", type=float, default=20.0, help="sim time limit per push, s")


def run(args: argparse.Namespace) -> int:
    """Runs the demo; returns 0 when every push ran to its end, 1 if one was rejected or
    did not finish within ``--timeout`` (the table says why).

    Raises:
        ValueError: bad options (unknown object, link or action, non-positive numbers).
        OSError: the output folder or a file cannot be written.
    """
    actions = [a.strip() for a in str(args.actions).split(",") if a.strip()]
    for a in actions:
        if a not in ACTIONS:
            raise ValueError(f"--actions: unknown primitive {a!r}, expected some of {ACTIONS}")
    if not actions:
        raise ValueError("--actions: expected at least one primitive")
    pushes = len(actions) if args.pushes is None else int(args.pushes)
    if pushes < 1:
        raise ValueError(f"--pushes: expected >= 1, got {args.pushes}")
    for name in ("distance", "max_force", "timeout"):
        value = float(getattr(args, name))
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"--{name.replace('_', '-')}: expected a positive number, got {value}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    meshcat = None
    if not args.no_meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    scenario = Scenario(
        objects=[ObjectPlacement(name=args.object)],
        camera=CameraConfig(width=int(args.width), height=int(args.height)),
    )
    pd = build_push_diagram(scenario, meshcat=meshcat)
    key = next(iter(pd.station.objects))
    obj, instances = pd.station.objects[key]
    truth = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
    link = _movable_link(truth, args.link)
    joint = pushed_joint(truth, link)
    print(f"ipm demo: {obj.name}, pushing link {link!r} (joint {joint.name if joint else '-'})")
    if meshcat is not None:
        meshcat.StartRecording()
    primitive_config = PushPrimitiveConfig(distance=args.distance, max_force=args.max_force)
    wall0 = time.perf_counter()
    # The discrete camera publishes its first image at its first tick: let it take one.
    pd.simulator.AdvanceTo(pd.context.get_time() + 1.5 / pd.station.camera.fps)
    _save_png(pd, out / "frame_00_start.png")
    outcomes = []
    for k in range(pushes):
        action = actions[k % len(actions)]
        points = link_points_W(pd.station, pd.plant_context, link)
        command = push_primitive(points, action, link=k, config=primitive_config)
        cloud = object_points_W(pd.station, pd.plant_context, key)
        outcome = execute_push(pd, command, timeout=args.timeout, object_points=cloud)
        outcomes.append(outcome)
        _save_png(pd, out / f"frame_{k + 1:02d}_{action}.png")
        print(
            f"  push {k + 1}/{pushes} {action}: {outcome.phase} after {outcome.sim_time:.1f} s"
            + (f" ({outcome.status})" if outcome.status else ""),
            flush=True,
        )
    wall = time.perf_counter() - wall0

    names = list(outcomes[0].displacements[key])
    header = (
        ["push", "action", "end"]
        + [f"{n} [{outcomes[0].displacements[key][n][0]}]" for n in names]
        + ["peak F [N]", "cap [N]"]
    )
    rows = [header]
    for k, o in enumerate(outcomes):
        rows.append(
            [str(k + 1), o.command.action, o.phase]
            + [f"{o.displacements[key][n][1]:+.1f}" for n in names]
            + [f"{o.peak_force:.1f}", f"{o.command.max_force:.1f}"]
        )
    print(_format_table(rows))
    sim = pd.context.get_time()
    print(f"simulated {sim:.1f} s in {wall:.1f} s wall (real-time factor {sim / wall:.2f})")
    if meshcat is not None:
        path = save_meshcat_replay(meshcat, out / "replay.html")
        print(f"replay: {path}")
    print(f"frames: {out}")
    # A push cut short (timed out, blocked) still ends "done" and says so in the table; a
    # rejected command or an interaction that never finished is a failure of the demo.
    ok = all(o.phase == "done" for o in outcomes)
    return 0 if ok else 1


def main(argv=None) -> int:
    """Runs ``ipm demo`` on its own: ``python -m diagrams.demo --help``."""
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
