"""Renders a catalog object alone on a plain table at the default camera.

A minimal scene (plant, scene graph, a plain grey table top at z = 0, one
``RgbdSensor`` with ``RenderEngineVtk``) for tests and the feature-count
benchmark; the full station lives in ``diagrams/station.py``. The camera is the
project's default: 45 degree vertical field of view, at p_WC = (0.6, -0.8, 0.75)
looking at (0.6, 0, 0.05) with world z up in the image.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Box as BoxShape
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from diagrams.objects.catalog import CatalogObject
from diagrams.objects.ground_truth import ObjectGroundTruth

__all__ = ["ObjectView", "default_camera_pose", "render_object"]

#: The default camera position and look-at point in the world, metres.
CAMERA_POSITION_W = (0.6, -0.8, 0.75)
CAMERA_TARGET_W = (0.6, 0.0, 0.05)
#: The default vertical field of view, radians.
CAMERA_FOV_Y = np.radians(45.0)


def default_camera_pose(
    p_WC: tuple[float, float, float] = CAMERA_POSITION_W,
    p_WT: tuple[float, float, float] = CAMERA_TARGET_W,
) -> RigidTransform:
    """X_WC of a camera at ``p_WC`` looking at ``p_WT``, world z up in the image.

    Drake's camera frame: +z forward, +x right, +y down.

    Raises:
        ValueError: if the camera looks straight up or down, or at itself.
    """
    p_WC = np.asarray(p_WC, dtype=float)
    forward = np.asarray(p_WT, dtype=float) - p_WC
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError(f"p_WT: expected a point away from the camera {p_WC}, got {p_WT}")
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        raise ValueError(f"p_WT: the camera cannot look straight along z, got {p_WT}")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return RigidTransform(RotationMatrix(np.column_stack([right, down, forward])), p_WC)


@dataclass(frozen=True, kw_only=True)
class ObjectView:
    """One rendered frame of an object and its ground truth.

    Attributes:
        rgb: (H, W, 3) uint8 colour image.
        label: (H, W) int32 label image (body index per pixel).
        depth: (H, W) float32 depth image, metres.
        ground_truth: the object's ground truth at the rendered configuration.
    """

    rgb: np.ndarray
    label: np.ndarray
    depth: np.ndarray
    ground_truth: ObjectGroundTruth


def render_object(
    obj: CatalogObject,
    *,
    width: int = 640,
    height: int = 480,
    positions: Mapping[str, float] | None = None,
    X_WC: RigidTransform | None = None,
    depth: bool = True,
) -> ObjectView:
    """Renders ``obj`` at its default pose on a plain table.

    Args:
        obj: the catalog object.
        width, height: the image size, pixels.
        positions: joint name -> position (rad or m) to set before rendering.
        X_WC: the camera pose; the project's default camera if None.
        depth: also render the depth image (otherwise ``depth`` is all NaN).

    Returns:
        The colour, label and depth images and the ground truth.

    Raises:
        ValueError: for a bad image size or an unknown joint name.
    """
    if width < 8 or height < 8:
        raise ValueError(f"width, height: expected at least 8 pixels, got {width} x {height}")
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    table = BoxShape(1.2, 1.2, 0.05)
    X_WT = RigidTransform([0.6, 0.0, -0.025])
    plant.RegisterVisualGeometry(
        plant.world_body(), X_WT, table, "preview_table", np.array([0.55, 0.55, 0.55, 1.0])
    )
    plant.RegisterCollisionGeometry(
        plant.world_body(), X_WT, table, "preview_table", CoulombFriction(0.5, 0.4)
    )
    instances = obj.add_to_plant(plant)
    plant.Finalize()
    core = RenderCameraCore(
        "vtk",
        CameraInfo(width=width, height=height, fov_y=CAMERA_FOV_Y),
        ClippingRange(0.01, 10.0),
        RigidTransform(),
    )
    sensor = builder.AddSystem(
        RgbdSensor(
            parent_id=scene_graph.world_frame_id(),
            X_PB=default_camera_pose() if X_WC is None else X_WC,
            color_camera=ColorRenderCamera(core, False),
            depth_camera=DepthRenderCamera(core, DepthRange(0.01, 10.0)),
        )
    )
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    q = plant.GetPositions(plant_context)
    for name, value in (positions or {}).items():
        joint = None
        for instance in instances:
            if plant.HasJointNamed(name, instance):
                joint = plant.GetJointByName(name, instance)
        if joint is None or joint.num_positions() != 1:
            raise ValueError(
                f"positions: {name!r} is not a one-degree-of-freedom joint of {obj.name}"
            )
        q[joint.position_start()] = float(value)
    plant.SetPositions(plant_context, q)
    sensor_context = sensor.GetMyContextFromRoot(context)
    rgb = sensor.color_image_output_port().Eval(sensor_context).data[:, :, :3].copy()
    label = sensor.label_image_output_port().Eval(sensor_context).data[:, :, 0].astype(np.int32)
    if depth:
        image = sensor.depth_image_32F_output_port().Eval(sensor_context).data[:, :, 0].copy()
    else:
        image = np.full((height, width), np.nan, dtype=np.float32)
    return ObjectView(
        rgb=rgb,
        label=label,
        depth=image,
        ground_truth=obj.ground_truth(plant, plant_context, instances),
    )
