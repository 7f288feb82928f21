"""The RGB-D manipulation station: arm, table, floor, catalog objects and a rendered camera.

:func:`MakeStation` turns a :class:`diagrams.scenario.Scenario` into a built Drake
``Diagram`` whose ports are exported as ``"{model}.{port}"``:

.. pydrake_system::

    name: station
    input_ports:
    - arm.torque
    output_ports:
    - arm.state
    - camera0.rgb_image
    - camera0.depth_image
    - camera0.label_image
    - plant.contact_results
    - plant.body_poses
    - query_object

- ``arm.torque``: the 7 joint torques of the arm (N*m), applied directly to its actuators
  (no controller inside the station: add gravity compensation yourself, see
  :func:`arm_gravity_torque`).
- ``arm.state``: 14 values, the arm's joint positions (rad) then velocities (rad/s).
- ``camera0.*``: the images of the camera named in the scenario (RGBA8 color, 32-bit float
  depth in metres, 16-bit render labels; a label is the index of the body a pixel shows),
  sampled at the camera's rate. The camera is a sub-diagram named after it (``camera0``):
  one ``RgbdSensor`` (``rgbd_sensor``) and a ``ZeroOrderHold`` per sampled image
  (``color_image_hold``, ``depth_image_32f_hold``, ``label_image_hold``), so a tick renders
  exactly the images the station exports (Drake's ``RgbdSensorDiscrete`` would also hold
  and so render a 16-bit depth image nobody reads). With
  ``CameraConfig.label_image = "on_demand"`` the label image is the sensor's unsampled
  port instead: rendered only when it is evaluated, at the current configuration, so a
  run that never reads it renders only color and depth.
- ``plant.contact_results``, ``plant.body_poses``: the plant's outputs of those names.
- ``query_object``: the SceneGraph's query object.

The world is z up with the table top at z = 0; the arm's base stands at the origin facing +x.

Plant choice (measured): a discrete plant with a 2 ms step and the SAP solver, hydroelastic
contact with point contact as the fallback. Every collision geometry whose model gives no
hydroelastic properties (the catalog objects) is made compliant through SceneGraph's default
proximity properties (``Scenario.default_compliance``, modulus 1e7 Pa); the table top and the
floor are rigid hydroelastic, the fingertip compliant. With point contact instead, a flat
object resting on the table touches it at one point, rocks and sinks by about 1 cm. Only the
arm's fingertip (and its rod) collide, so the arm itself adds almost no contact work.

Joints that a catalog object says hold by dry friction (``CatalogObject.joint_friction``,
e.g. the laptop's hinge) get it from a :class:`systems.joint_friction.JointStiction`
(``joint_friction``) on the plant's applied generalized force input: Drake 1.51's joints
have viscous damping only.
"""

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    RenderCameraCore,
    RenderEngineVtkParams,
    Role,
    SceneGraph,
    SceneGraphConfig,
    StartMeshcat,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import ModelInstanceIndex, PrismaticJoint
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import ZeroOrderHold
from pydrake.systems.sensors import (
    CameraInfo,
    ImageDepth32F,
    ImageLabel16I,
    ImageRgba8U,
    RgbdSensor,
)

from diagrams.scenario import CameraConfig, Scenario
from systems.joint_friction import (
    STICK_DEFLECTION,
    JointStiction,
    StictionJoint,
    stiction_gains,
)

__all__ = [
    "ARM_URL",
    "FLOOR_URL",
    "MODELS_DIR",
    "PACKAGE_XML",
    "RENDERER_NAME",
    "TABLE_URL",
    "MakeStation",
    "Station",
    "StationCamera",
    "add_ipm_package",
    "arm_gravity_torque",
    "camera_pose_from_look_at",
    "save_meshcat_replay",
]

#: The folder of the shipped models and its package.xml (package name ``ipm_models``).
MODELS_DIR = Path(__file__).resolve().parent / "models"
PACKAGE_XML = MODELS_DIR / "package.xml"
ARM_URL = "package://ipm_models/iiwa14/iiwa14.sdf"
TABLE_URL = "package://ipm_models/table/table.sdf"
FLOOR_URL = "package://ipm_models/floor/floor.sdf"
#: SceneGraph renderer name of the station's RenderEngineVtk.
RENDERER_NAME = "vtk"


@dataclass(frozen=True, kw_only=True)
class StationCamera:
    """The station camera's calibration.

    Attributes:
        name: camera name (the prefix of its ports).
        width, height: image size, pixels.
        fps: image rate, frames per second.
        K: 3x3 intrinsic matrix (pixels), read-only.
        X_WC: 4x4 pose of the camera frame C in the world (m), read-only; Drake's camera
            frame: +z forward, +x right, +y down.
        depth_min_m, depth_max_m: the measured depth range (m); nearer pixels read 0,
            farther ones +inf.
    """

    name: str
    width: int
    height: int
    fps: float
    K: np.ndarray
    X_WC: np.ndarray
    depth_min_m: float
    depth_max_m: float


@dataclass(frozen=True, kw_only=True)
class Station:
    """A built station; see the module docstring for its ports.

    Attributes:
        diagram: the built Diagram (named "station").
        plant: its MultibodyPlant (named "plant").
        scene_graph: its SceneGraph (named "scene_graph").
        arm: the arm's model instance.
        objects: object key (the placement's model_name or the catalog name) ->
            (CatalogObject, the model instances it added).
        camera: the camera's calibration.
        meshcat: the Meshcat instance visualized into, or None.
        scenario: the scenario the station was built from.
    """

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    arm: ModelInstanceIndex
    objects: dict[str, tuple[object, list[ModelInstanceIndex]]]
    camera: StationCamera
    meshcat: Meshcat | None
    scenario: Scenario

    def arm_q0(self) -> np.ndarray:
        """The arm's initial joint positions (rad), from the scenario."""
        return np.deg2rad(np.asarray(self.scenario.arm_q0_deg, dtype=float))


def add_ipm_package(parser: Parser) -> None:
    """Register the shipped ``ipm_models`` package with ``parser`` (idempotent).

    Raises:
        OSError: the package.xml is missing.
    """
    if not PACKAGE_XML.is_file():
        raise OSError(f"model package file {PACKAGE_XML} does not exist")
    if not parser.package_map().Contains("ipm_models"):
        parser.package_map().AddPackageXml(str(PACKAGE_XML))


def camera_pose_from_look_at(position_m, target_m) -> RigidTransform:
    """Pose X_WC of a camera at ``position_m`` looking at ``target_m`` with world z up.

    Args:
        position_m: camera position in the world, 3 values (m).
        target_m: the point the optical axis passes through, 3 values (m).

    Returns:
        X_WC in Drake's camera convention (+z forward, +x right, +y down; world +z points
        up in the image).

    Raises:
        ValueError: the points coincide, are not finite, or the view is vertical.
    """
    p = np.asarray(position_m, dtype=float)
    t = np.asarray(target_m, dtype=float)
    if (
        p.shape != (3,)
        or t.shape != (3,)
        or not (np.all(np.isfinite(p)) and np.all(np.isfinite(t)))
    ):
        raise ValueError(
            f"position_m, target_m: expected two finite 3-vectors, got {position_m!r}, {target_m!r}"
        )
    forward = t - p
    norm = np.linalg.norm(forward)
    if norm < 1e-9:
        raise ValueError(f"target_m: got {target_m!r}, the same point as position_m")
    z = forward / norm
    right = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:
        raise ValueError(
            f"target_m: got {target_m!r}, straight above or below position_m {position_m!r}; "
            "expected a view that is not vertical (world z is image up)"
        )
    x = right / np.linalg.norm(right)
    y = np.cross(z, x)
    return RigidTransform(RotationMatrix(np.column_stack([x, y, z])), p)


def _placement_pose(pose) -> RigidTransform | None:
    if pose is None:
        return None
    x, y, z, roll, pitch, yaw = (float(v) for v in pose)
    return RigidTransform(RollPitchYaw(np.deg2rad([roll, pitch, yaw])), [x, y, z])


def _add_models(plant: MultibodyPlant, url: str) -> list[ModelInstanceIndex]:
    parser = Parser(plant)
    add_ipm_package(parser)
    try:
        return parser.AddModelsFromUrl(url)
    except RuntimeError as e:
        raise ValueError(f"model {url} ({MODELS_DIR}): Drake failed to parse it: {e}") from e


def _add_camera(
    builder: DiagramBuilder, scene_graph: SceneGraph, config: CameraConfig
) -> tuple[Diagram, StationCamera]:
    """Adds the camera diagram (named ``config.name``) and connects its query input.

    The camera is one ``RgbdSensor`` whose color and 32-bit depth images are sampled by
    two ``ZeroOrderHold`` systems at ``config.fps`` (and its label image by a third one
    when ``config.label_image == "sampled"``; on demand it is the sensor's own, unsampled
    port). Drake's ``RgbdSensorDiscrete`` also holds the sensor's 16-bit depth image,
    which RenderEngineVtk renders again from scratch: a third render at every tick that
    no station port exposes (measured 9 ms per 640x480 frame).
    """
    info = CameraInfo(
        width=config.width, height=config.height, fov_y=float(np.deg2rad(config.fov_y_deg))
    )
    core = RenderCameraCore(
        RENDERER_NAME,
        info,
        ClippingRange(near=config.clipping_near_m, far=config.clipping_far_m),
        RigidTransform(),
    )
    color = ColorRenderCamera(core, show_window=False)
    depth = DepthRenderCamera(core, DepthRange(config.depth_min_m, config.depth_max_m))
    X_WC = camera_pose_from_look_at(config.position_m, config.target_m)
    period = 1.0 / config.fps

    camera_builder = DiagramBuilder()
    sensor = camera_builder.AddSystem(
        RgbdSensor(
            parent_id=scene_graph.world_frame_id(),
            X_PB=X_WC,
            color_camera=color,
            depth_camera=depth,
        )
    )
    sensor.set_name("rgbd_sensor")
    camera_builder.ExportInput(sensor.query_object_input_port(), "query_object")

    def hold(port: OutputPort, model, name: str) -> None:
        zoh = camera_builder.AddSystem(ZeroOrderHold(period, AbstractValue.Make(model)))
        zoh.set_name(f"{name}_hold")
        camera_builder.Connect(port, zoh.get_input_port())
        camera_builder.ExportOutput(zoh.get_output_port(), name)

    w, h = config.width, config.height
    hold(sensor.color_image_output_port(), ImageRgba8U(w, h), "color_image")
    hold(sensor.depth_image_32F_output_port(), ImageDepth32F(w, h), "depth_image_32f")
    if config.label_image == "sampled":
        hold(sensor.label_image_output_port(), ImageLabel16I(w, h), "label_image")
    else:
        camera_builder.ExportOutput(sensor.label_image_output_port(), "label_image")
    camera_diagram = camera_builder.Build()
    camera_diagram.set_name(config.name)
    builder.AddSystem(camera_diagram)
    builder.Connect(
        scene_graph.get_query_output_port(), camera_diagram.GetInputPort("query_object")
    )

    K = np.array(info.intrinsic_matrix(), dtype=float)
    K.setflags(write=False)
    X = np.array(X_WC.GetAsMatrix4(), dtype=float)
    X.setflags(write=False)
    camera = StationCamera(
        name=config.name,
        width=config.width,
        height=config.height,
        fps=config.fps,
        K=K,
        X_WC=X,
        depth_min_m=config.depth_min_m,
        depth_max_m=config.depth_max_m,
    )
    return camera_diagram, camera


def _add_joint_friction(
    builder: DiagramBuilder, plant: MultibodyPlant, objects: dict, time_step: float
) -> None:
    """Adds one JointStiction for every object joint with dry friction (if any)."""
    joints = [
        (plant.GetJointByName(name, instances[0]), tau)
        for obj, instances in objects.values()
        for name, tau in obj.joint_friction.items()
    ]
    if not joints:
        return
    context = plant.CreateDefaultContext()
    M = plant.CalcMassMatrix(context)
    specs = []
    for joint, tau in joints:
        if joint.num_velocities() != 1:
            raise ValueError(
                f"joint_friction: joint {joint.name()!r} has {joint.num_velocities()} "
                "velocities, expected a one-degree-of-freedom joint"
            )
        kind = "prismatic" if isinstance(joint, PrismaticJoint) else "revolute"
        v = joint.velocity_start()
        stiffness, damping = stiction_gains(
            tau_max=tau, inertia=M[v, v], period=time_step, deflection=STICK_DEFLECTION[kind]
        )
        specs.append(
            StictionJoint(
                position_index=joint.position_start(),
                velocity_index=v,
                tau_max=tau,
                stiffness=stiffness,
                damping=damping,
            )
        )
    friction = builder.AddSystem(
        JointStiction(
            num_positions=plant.num_positions(),
            num_velocities=plant.num_velocities(),
            joints=specs,
            period=time_step,
        )
    )
    friction.set_name("joint_friction")
    builder.Connect(plant.get_state_output_port(), friction.get_input_port())
    builder.Connect(friction.get_output_port(), plant.get_applied_generalized_force_input_port())


def MakeStation(scenario: Scenario, *, meshcat: Meshcat | None = None) -> Station:
    """Build the station described by ``scenario``.

    Args:
        scenario: the scene (plant settings, arm posture, objects, camera); validated here.
        meshcat: visualize into this Meshcat (with contact forces); None starts one only if
            ``scenario.meshcat`` is true.

    Returns:
        The built :class:`Station`. Its diagram's default context has the arm at
        ``scenario.arm_q0_deg`` and the objects at their placements.

    Raises:
        ValueError: a bad scenario field, an unknown object name (the message lists the
            known ones), two objects with one model name, or a model file Drake cannot
            parse (the message names the file and carries the parser's message).
        OSError: a model file cannot be read.
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    scenario.validate()
    if meshcat is not None and not isinstance(meshcat, Meshcat):
        raise ValueError(f"meshcat: expected a pydrake Meshcat or None, got {type(meshcat)}")

    builder = DiagramBuilder()
    scene_graph_config = SceneGraphConfig()
    defaults = scene_graph_config.default_proximity_properties
    defaults.compliance_type = scenario.default_compliance
    defaults.hydroelastic_modulus = scenario.default_hydroelastic_modulus_pa
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=scenario.time_step_s,
            contact_model=scenario.contact_model,
            discrete_contact_approximation=scenario.discrete_contact_approximation,
        ),
        scene_graph_config,
        builder,
    )
    scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams()))

    (arm,) = _add_models(plant, ARM_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", arm))
    (table,) = _add_models(plant, TABLE_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("table_link", table))
    (floor,) = _add_models(plant, FLOOR_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("floor_link", floor))

    objects = {}
    if scenario.objects:
        from diagrams.objects import get_object  # engineer B's catalog

        for i, placement in enumerate(scenario.objects):
            obj = get_object(placement.name, **dict(placement.params))
            key = placement.model_name or obj.name
            if key in objects:
                raise ValueError(
                    f"objects[{i}].model_name: {key!r} is already placed; give each copy of "
                    "an object its own model_name"
                )
            try:
                instances = obj.add_to_plant(
                    plant, X_WO=_placement_pose(placement.pose), model_name=placement.model_name
                )
            except RuntimeError as e:
                raise ValueError(
                    f"objects[{i}] ({placement.name}): Drake failed to add the model: {e}"
                ) from e
            objects[key] = (obj, list(instances))
    plant.Finalize()
    plant.SetDefaultPositions(arm, np.deg2rad(np.asarray(scenario.arm_q0_deg, dtype=float)))

    _add_joint_friction(builder, plant, objects, scenario.time_step_s)
    camera_diagram, camera = _add_camera(builder, scene_graph, scenario.camera)

    if meshcat is None and scenario.meshcat:
        meshcat = StartMeshcat()
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration)
        )
        visualizer.set_name("meshcat_visualizer")
        contact = ContactVisualizer.AddToBuilder(builder, plant, meshcat, ContactVisualizerParams())
        contact.set_name("contact_visualizer")

    builder.ExportInput(plant.get_actuation_input_port(arm), "arm.torque")
    builder.ExportOutput(plant.get_state_output_port(arm), "arm.state")
    name = scenario.camera.name
    builder.ExportOutput(camera_diagram.GetOutputPort("color_image"), f"{name}.rgb_image")
    builder.ExportOutput(camera_diagram.GetOutputPort("depth_image_32f"), f"{name}.depth_image")
    builder.ExportOutput(camera_diagram.GetOutputPort("label_image"), f"{name}.label_image")
    builder.ExportOutput(plant.get_contact_results_output_port(), "plant.contact_results")
    builder.ExportOutput(plant.get_body_poses_output_port(), "plant.body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")

    diagram = builder.Build()
    diagram.set_name("station")
    return Station(
        diagram=diagram,
        plant=plant,
        scene_graph=scene_graph,
        arm=arm,
        objects=objects,
        camera=camera,
        meshcat=meshcat,
        scenario=scenario,
    )


def arm_gravity_torque(
    plant: MultibodyPlant, plant_context: Context, arm: ModelInstanceIndex
) -> np.ndarray:
    """Joint torques (N*m, 7) that hold the arm against gravity at ``plant_context``.

    Args:
        plant: the station's plant (finalized).
        plant_context: a context of ``plant`` (the configuration to compensate at).
        arm: the arm's model instance.

    Returns:
        tau = -tau_g for the arm's joints, in actuator order (iiwa_joint_1..7).
    """
    tau_g = plant.CalcGravityGeneralizedForces(plant_context)
    return -plant.GetVelocitiesFromArray(arm, tau_g)


def save_meshcat_replay(meshcat: Meshcat, path: str | Path) -> Path:
    """Stop and publish ``meshcat``'s recording, and save it as a self-contained HTML page.

    Call ``meshcat.StartRecording()`` before simulating. The file is written atomically
    (a temporary file in the same folder, then renamed).

    Args:
        meshcat: the Meshcat that recorded.
        path: the HTML file to write (its folder must exist).

    Returns:
        The path written.

    Raises:
        OSError: the file cannot be written.
    """
    if not isinstance(meshcat, Meshcat):
        raise ValueError(f"meshcat: expected a pydrake Meshcat, got {type(meshcat).__name__}")
    path = Path(path)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    html = meshcat.StaticHtml()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(html)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a replay is for sharing
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
