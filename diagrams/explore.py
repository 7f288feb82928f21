"""ipm explore: push an unknown object until its kinematic model is found, and save it.

Builds the full interactive-perception system (:mod:`diagrams.interactive_perception`)
around one object - a catalog name or the user's own SDFormat/URDF file - and runs
interactions (one push each: approach, push, retract) chosen by the planner in the slot
(``--planner random``: the seeded baseline; ``--planner learned``: the relational
planner of thesis chapter 11, learning online from each push's reward, with prior
experience from ``--experience FILE`` if given) among the six push primitives on the
links perceived so far, until the model has been
unchanged for ``--stable`` interactions or ``--pushes`` pushes are spent. Prints one line
per interaction and, at the end, the confidence table per pair of joined bodies.

Writes into ``--out``: ``report.json`` (:mod:`diagrams.report`, world frame),
``model.sdf`` (+ ``model_body_<id>.obj`` hulls) of the discovered object, the overlays
``interaction_NN_before.png``/``_after.png`` (features coloured by body; the joint axes
on the after frame), with ``--planner learned`` ``experience.json`` (the experience
table after the run; ``--experience`` is read, never written) and ``replay.html`` (a
Meshcat replay with the discovered axes drawn, unless ``--no-replay``). Files are
written to a staging folder next to ``--out`` and moved in at the end: a failed run
leaves nothing partial in ``--out``.

A model file is placed with its model frame at ``--object-pose`` (default
0.6,0,0,0,0,0: on the table, 0.6 m in front of the arm); its bodies welded to the world
stay fixed. A catalog object defaults to its catalog pose.

Ground truth (the simulated object's joints) is read only to fill the report's
``ground_truth`` errors, never to perceive or to act.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = [
    "DEFAULT_FILE_POSE",
    "abort_out_dir",
    "add_arguments",
    "commit_out_dir",
    "explore_setup",
    "make_planner",
    "parse_pose",
    "prepare_out_dir",
    "run",
]

#: Where a user's model file is placed (x, y, z in m; roll, pitch, yaw in degrees).
DEFAULT_FILE_POSE = (0.6, 0.0, 0.0, 0.0, 0.0, 0.0)


def parse_pose(text: str) -> list[float]:
    """Parses ``X,Y,Z,ROLL,PITCH,YAW`` (metres, degrees).

    Raises:
        ValueError: not six finite numbers.
    """
    try:
        values = [float(v) for v in str(text).split(",")]
    except ValueError as e:
        raise ValueError(
            f"--object-pose: expected X,Y,Z,ROLL,PITCH,YAW numbers, got {text!r}"
        ) from e
    if len(values) != 6 or not all(np.isfinite(values)):
        raise ValueError(f"--object-pose: expected 6 finite numbers, got {text!r}")
    return values


def prepare_out_dir(out: str | os.PathLike) -> tuple[Path, Path, bool]:
    """Checks that ``out`` can be written and makes a staging folder beside it.

    Returns:
        (out, staging folder, whether ``out`` was created here).

    Raises:
        OSError: ``out`` is a file, or it or its staging folder cannot be created or
            written.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OSError(f"--out: {out} exists and is not a folder")
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"--out: cannot create {out}: {e.strerror or e}") from e
    if not os.access(out, os.W_OK | os.X_OK):
        if created:
            out.rmdir()
        raise OSError(f"--out: {out} is not writable")
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    except OSError as e:
        if created:
            out.rmdir()
        raise OSError(f"--out: cannot write next to {out}: {e.strerror or e}") from e
    return out, staging, created


def commit_out_dir(staging: Path, out: Path) -> list[str]:
    """Moves every file of ``staging`` into ``out`` and removes ``staging``."""
    names = []
    for f in sorted(staging.iterdir()):
        os.replace(f, out / f.name)
        names.append(f.name)
    staging.rmdir()
    return names


def abort_out_dir(staging: Path, out: Path, created: bool) -> None:
    """Removes the staging folder (and ``out`` if this run created it and it is empty)."""
    shutil.rmtree(staging, ignore_errors=True)
    if created:
        try:
            out.rmdir()
        except OSError:
            pass


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the explore options to ``parser``."""
    parser.add_argument(
        "--object", required=True, help="catalog object name, or a .sdf/.urdf model file"
    )
    parser.add_argument(
        "--object-pose",
        default=None,
        help="X,Y,Z,ROLL,PITCH,YAW (m, degrees) of the object's model frame; default: the "
        "catalog pose, or 0.6,0,0,0,0,0 for a model file",
    )
    parser.add_argument("--mode", choices=("rgbd", "monocular"), default="rgbd")
    parser.add_argument("--pushes", type=int, default=10, help="push budget (default 10)")
    parser.add_argument(
        "--stable",
        type=int,
        default=3,
        help="stop after this many interactions without a change of the model (default 3)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random choices")
    parser.add_argument("--out", default="explore_out", help="output folder")
    parser.add_argument("--meshcat", action="store_true", help="show the run in Meshcat live")
    parser.add_argument("--no-replay", action="store_true", help="do not write replay.html")
    parser.add_argument("--width", type=int, default=640, help="camera width, px")
    parser.add_argument("--height", type=int, default=480, help="camera height, px")
    parser.add_argument("--fps", type=float, default=30.0, help="camera rate, frames per s")
    parser.add_argument("--max-features", type=int, default=500, help="features per push")
    parser.add_argument(
        "--distance", type=float, default=0.05, help="push distance past contact, m"
    )
    parser.add_argument(
        "--planner",
        choices=PLANNERS,
        default="random",
        help="the planner in the slot: the seeded random baseline, or the learned "
        "relational planner (thesis ch. 11) (default random)",
    )
    parser.add_argument(
        "--experience",
        default=None,
        metavar="FILE",
        help="with --planner learned: prior experience, an experience table written by "
        "an earlier run (experience.json) or by InstanceQFunction.save; read only",
    )


#: The planners ``--planner`` names.
PLANNERS = ("random", "learned")


def make_planner(
    planner: str = "random",
    *,
    experience: str | os.PathLike | None = None,
    seed: int = 0,
    primitives=None,
):
    """The planner system for the slot: None (the diagram's seeded random planner) or
    a :class:`~systems.relational_planner.RelationalPlanner`.

    Args:
        planner: "random" or "learned".
        experience: with "learned", an experience file to start from (read only).
        seed: seed of the learned planner's exploration and ties.
        primitives: the push-primitive parameters (``PushPrimitiveConfig``), or None.

    Raises:
        ValueError: an unknown planner, an experience file with the random planner, or
            an experience file that is missing, corrupt or not an experience table.
    """
    if planner not in PLANNERS:
        raise ValueError(f"--planner: expected one of {', '.join(PLANNERS)}, got {planner!r}")
    if planner == "random":
        if experience is not None:
            raise ValueError("--experience: needs --planner learned")
        return None
    from learning.qfunction import InstanceQFunction
    from planning.push_primitives import PushPrimitiveConfig
    from systems.relational_planner import RelationalPlanner, RelationalPlannerConfig

    q = None
    if experience is not None:
        try:
            q = InstanceQFunction.load(experience)
        except ValueError as e:
            raise ValueError(f"--experience: {e}") from e
    config = RelationalPlannerConfig(
        seed=int(seed), primitives=primitives if primitives is not None else PushPrimitiveConfig()
    )
    return RelationalPlanner(q=q, config=config)


def _check_args(args) -> None:
    if int(args.pushes) < 1:
        raise ValueError(f"--pushes: expected >= 1, got {args.pushes}")
    if int(args.stable) < 1:
        raise ValueError(f"--stable: expected >= 1, got {args.stable}")
    if int(args.seed) < 0:
        raise ValueError(f"--seed: expected >= 0, got {args.seed}")
    for name in ("width", "height", "max_features"):
        if int(getattr(args, name)) < 1:
            raise ValueError(
                f"--{name.replace('_', '-')}: expected >= 1, got {getattr(args, name)}"
            )
    for name in ("fps", "distance"):
        v = float(getattr(args, name))
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"--{name}: expected a positive number, got {v}")


def explore_setup(
    object_name: str,
    *,
    object_pose: str | None = None,
    mode: str = "rgbd",
    pushes: int = 10,
    stable: int = 3,
    seed: int = 0,
    width: int = 640,
    height: int = 480,
    fps: float = 30.0,
    max_features: int = 500,
    distance: float = 0.05,
):
    """The object, station scenario and loop parameters of one explore run.

    The same options as the command line (``ipm explore``, ``ipm bench explore``).

    Args:
        object_name: a catalog name or a .sdf/.urdf model file.
        object_pose: "X,Y,Z,ROLL,PITCH,YAW" (m, degrees); None: the catalog pose, or
            :data:`DEFAULT_FILE_POSE` for a model file.
        mode: "rgbd" or "monocular".
        pushes: the push budget.
        stable: interactions without a model change that end the run.
        seed: seed of the scenario's and the loop's random choices.
        width, height: camera image size, px.
        fps: camera rate, frames per s.
        max_features: features tracked per push.
        distance: push distance past contact, m.

    Returns:
        (CatalogObject, Scenario, ExploreConfig).

    Raises:
        ValueError: an unknown object, a model file missing or not parsing, a bad pose or
            a bad number.
    """
    from diagrams.interactive_perception import ExploreConfig
    from diagrams.objects import get_object, object_names
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
    from perception.tracking import TrackerConfig
    from planning.push_primitives import PushPrimitiveConfig

    obj = get_object(object_name)  # ValueError: unknown, missing or unparsable
    is_file = object_name not in object_names()
    pose = parse_pose(object_pose) if object_pose is not None else None
    if pose is None and is_file:
        pose = list(DEFAULT_FILE_POSE)
    scenario = Scenario(
        objects=[ObjectPlacement(name=object_name, pose=pose)],
        camera=CameraConfig(width=int(width), height=int(height), fps=float(fps)),
        random_seed=int(seed),
    )
    config = ExploreConfig(
        mode=mode,
        max_pushes=int(pushes),
        stable_interactions=int(stable),
        seed=int(seed),
        tracker=TrackerConfig(max_features=int(max_features)),
        primitives=PushPrimitiveConfig(distance=float(distance)),
    )
    return obj, scenario, config


def _draw_axes_in_meshcat(meshcat, model) -> None:
    from pydrake.geometry import Cylinder, Rgba
    from pydrake.math import RigidTransform, RotationMatrix

    for j in model.joints:
        if j.type not in ("revolute", "prismatic") or not np.all(np.isfinite(j.axis)):
            continue
        try:
            centre = model.body(j.child).points.mean(axis=0)
        except ValueError:
            continue
        if j.type == "revolute":
            p = j.point + ((centre - j.point) @ j.axis) * j.axis
            color = Rgba(1.0, 0.8, 0.0, 1.0)
        else:
            p = centre
            color = Rgba(0.0, 0.8, 1.0, 1.0)
        path = f"discovered/joint_{j.parent}_{j.child}"
        meshcat.SetObject(path, Cylinder(0.004, 0.3), color)
        R = RotationMatrix.MakeFromOneVector(np.asarray(j.axis, float), 2)
        meshcat.SetTransform(path, RigidTransform(R, p))


def run(args: argparse.Namespace) -> int:
    """Runs ``ipm explore``; returns 0 when a model was found, 1 when not.

    Raises:
        ValueError: bad options (unknown object, a model file missing or not parsing, a
            malformed pose or number); reported by ``ipm`` as one line, exit 2.
        OSError: the output folder cannot be written (exit 2).
    """
    _check_args(args)
    obj, scenario, config = explore_setup(
        args.object,
        object_pose=args.object_pose,
        mode=args.mode,
        pushes=args.pushes,
        stable=args.stable,
        seed=args.seed,
        width=args.width,
        height=args.height,
        fps=args.fps,
        max_features=args.max_features,
        distance=args.distance,
    )
    planner = make_planner(
        getattr(args, "planner", "random"),
        experience=getattr(args, "experience", None),
        seed=args.seed,
        primitives=config.primitives,
    )
    out, staging, created = prepare_out_dir(args.out)
    try:
        status = _explore(args, scenario, config, obj, out, staging, planner=planner)
    except BaseException:
        abort_out_dir(staging, out, created)
        raise
    return status


def _explore(args, scenario, config, obj, out: Path, staging: Path, *, planner=None) -> int:
    from diagrams.interactive_perception import build_interactive_perception
    from diagrams.overlays import save_interaction_overlays
    from diagrams.report import (
        build_report,
        confidence_table,
        features_to_json,
        ground_truth_body_names,
        ground_truth_errors,
        unmoved_free_bodies,
        write_report,
    )
    from perception.object_model import write_object_model

    wall0 = time.perf_counter()
    meshcat = None
    if args.meshcat or not args.no_replay:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        if args.meshcat:
            print(f"ipm explore: Meshcat at {meshcat.web_url()}", flush=True)
    ip = build_interactive_perception(scenario, config=config, planner=planner, meshcat=meshcat)
    key = next(iter(ip.station.objects))
    catalog_obj, instances = ip.station.objects[key]
    plant_context = ip.station.plant.GetMyContextFromRoot(ip.context)
    truth = catalog_obj.ground_truth(ip.station.plant, plant_context, instances)
    if meshcat is not None:
        meshcat.StartRecording()
    cam = ip.station.camera
    print(
        f"ipm explore: {obj.name} ({args.mode}, camera {cam.width}x{cam.height} at "
        f"{cam.fps:g} Hz), at most {config.max_pushes} pushes, "
        f"{getattr(args, 'planner', 'random')} planner",
        flush=True,
    )

    truths = [truth]  # after each interaction too: which free bases a push moved

    def progress(rec) -> None:
        truths.append(catalog_obj.ground_truth(ip.station.plant, plant_context, instances))
        c = rec.command
        what = f"{c.action} on link {c.link}" if c is not None else "no push"
        bodies = len(set(rec.labels[rec.labels >= 0].tolist()))
        print(
            f"  interaction {rec.index + 1}: {what}: {rec.phase}"
            + (f" ({rec.status})" if rec.status else "")
            + f"; {rec.tracks.num_features} features x {rec.tracks.num_frames} frames, "
            f"{bodies} bodies; model: {len(rec.model.joints)} joints"
            f"; analysis {rec.times.analysis:.1f} s, simulation {rec.times.simulate:.1f} s",
            flush=True,
        )

    ip.run(on_interaction=progress)
    model = ip.model
    files = []
    features = []
    X_WC = np.asarray(cam.X_WC)
    for rec in ip.records:
        features += features_to_json(rec.tracks, rec.labels, rec.index)
        files += save_interaction_overlays(
            staging,
            f"interaction_{rec.index + 1:02d}",
            tracks=rec.tracks,
            labels=rec.labels,
            model=rec.model,
            before=rec.first_rgb,
            after=rec.last_rgb,
            X_WC=X_WC,
        )
    if planner is not None:  # The learned planner's experience, for the next run.
        planner.policy.q.save(staging / "experience.json")
        files.append("experience.json")
    if model.ok and model.bodies:
        try:
            sdf_path = write_object_model(model, staging, name="model")
            files += sorted(p.name for p in staging.iterdir() if p.name.startswith("model"))
            print(f"model: {out / sdf_path.name}")
        except ValueError as e:
            print(f"model: not written ({e})")
    if meshcat is not None:
        if model.ok:
            _draw_axes_in_meshcat(meshcat, model)
        if not args.no_replay:
            from diagrams.station import save_meshcat_replay

            save_meshcat_replay(meshcat, staging / "replay.html")
            files.append("replay.html")
    totals: dict[str, float] = {}
    interactions = []
    for rec in ip.records:
        t = rec.times.as_dict()
        for k, v in t.items():
            totals[k] = totals.get(k, 0.0) + v
        interactions.append(
            {
                "index": rec.index,
                "action": rec.command.action if rec.command is not None else None,
                "link": rec.command.link if rec.command is not None else None,
                "phase": rec.phase,
                "status": rec.status,
                "moved": rec.moved,
                "sim_time_s": float(rec.sim_time),
                "num_features": rec.tracks.num_features,
                "num_frames": rec.tracks.num_frames,
                "num_bodies": len(set(rec.labels[rec.labels >= 0].tolist())),
                "segmentation_message": rec.segmentation_message,
                "times_s": t,
            }
        )
    gt = ground_truth_errors(
        model,
        ground_truth_body_names(ip.records, truth),
        truth,
        unmoved=unmoved_free_bodies(truths),
    )
    report = build_report(
        command="explore",
        mode=args.mode,
        frame=model.frame if model.ok else "world",
        object_name=obj.name,
        model=model,
        features=features,
        interactions=interactions,
        pushes_used=ip.pushes_made,
        stop_reason=ip.stop_reason,
        stage_times_s=totals,
        wall_time_s=time.perf_counter() - wall0,
        ground_truth=gt,
        files=sorted(set(files)),
    )
    write_report(staging / "report.json", report)
    commit_out_dir(staging, out)
    print(f"stopped: {ip.stop_reason}")
    print(confidence_table(model))
    print(
        "ground truth: structure "
        + ("correct" if gt["structure_correct"] else "not correct")
        + "; "
        + ", ".join(
            f"{e['name']} ({e['type']}): "
            + (e["discovered_type"] or "not found")
            + (f", axis {e['axis_error_deg']:.1f} deg" if e["axis_error_deg"] is not None else "")
            for e in gt["joints"]
        )
    )
    print(f"report: {out / 'report.json'} ({report['wall_time_s']:.1f} s)")
    return 0 if model.ok else 1
