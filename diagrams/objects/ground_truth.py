"""Ground truth of an object, read from its own MultibodyPlant.

Used ONLY by tests, benchmarks, evaluation and scripted pushes in benchmarks:
perception and planning code never read it.

Everything is in the world frame W at the configuration of a given plant
context. Joint types are mapped to the four kinds perception reports
(``perception.evidence.JOINT_TYPES``): ``RevoluteJoint`` -> "revolute",
``PrismaticJoint`` -> "prismatic", ``WeldJoint`` -> "rigid", and a floating
joint (a free body) -> "disconnected" relative to the world. Any other Drake
joint type (ball, universal, planar, screw, ...) is also reported as
"disconnected" with its Drake type name kept in ``drake_type``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    ModelInstanceIndex,
    PrismaticJoint,
    RevoluteJoint,
    WeldJoint,
)
from pydrake.systems.framework import Context

from perception.evidence import as_frozen_array

__all__ = [
    "BodyGroundTruth",
    "JointGroundTruth",
    "ObjectGroundTruth",
    "compute_ground_truth",
]


@dataclass(frozen=True, kw_only=True)
class BodyGroundTruth:
    """One rigid body.

    Attributes:
        name: the body name (unique within the object).
        model: the name of the body's model instance.
        body_index: the body index; also its render label in the label image.
        X_WB: 4x4 pose of the body frame in the world (read-only array).
        fixed_to_world: True if the body is welded to the world, directly or
            through a chain of welds.
    """

    name: str
    model: str
    body_index: int
    X_WB: np.ndarray
    fixed_to_world: bool

    def __post_init__(self):
        object.__setattr__(self, "X_WB", as_frozen_array("X_WB", self.X_WB, shape=(4, 4)))


@dataclass(frozen=True, kw_only=True)
class JointGroundTruth:
    """One joint, in the world frame.

    Attributes:
        name: the joint name.
        type: "revolute", "prismatic", "rigid" or "disconnected".
        drake_type: Drake's joint type name (e.g. "revolute", "quaternion_floating").
        parent: the parent body name ("world" for the world body).
        child: the child body name.
        axis_W: unit axis direction in the world (revolute: rotation axis,
            prismatic: translation direction); NaN for other types.
        point_W: a point on the axis in the world, metres (the joint frame's
            origin on the parent; for prismatic joints the origin of the moving
            line); NaN for other types.
        lower, upper: position limits (rad or m); -inf/inf when unlimited or
            not a one-degree-of-freedom joint.
        q: the current position (rad or m); NaN when not one degree of freedom.
    """

    name: str
    type: str
    drake_type: str
    parent: str
    child: str
    axis_W: np.ndarray
    point_W: np.ndarray
    lower: float
    upper: float
    q: float

    def __post_init__(self):
        object.__setattr__(self, "axis_W", as_frozen_array("axis_W", self.axis_W, shape=(3,)))
        object.__setattr__(self, "point_W", as_frozen_array("point_W", self.point_W, shape=(3,)))
        if self.type not in ("revolute", "prismatic", "rigid", "disconnected"):
            raise ValueError(
                f"type: expected revolute, prismatic, rigid or disconnected, got {self.type!r}"
            )


@dataclass(frozen=True, kw_only=True)
class ObjectGroundTruth:
    """The bodies and joints of one catalog object at one configuration.

    Attributes:
        name: the catalog object's name.
        bodies: every body of the object's model instances.
        joints: every joint of those instances, floating joints of free bodies
            included (as "disconnected" to the world).
    """

    name: str
    bodies: tuple[BodyGroundTruth, ...]
    joints: tuple[JointGroundTruth, ...]

    def __post_init__(self):
        object.__setattr__(self, "bodies", tuple(self.bodies))
        object.__setattr__(self, "joints", tuple(self.joints))

    def body(self, name: str) -> BodyGroundTruth:
        """The body named ``name``.

        Raises:
            ValueError: if there is no such body.
        """
        for body in self.bodies:
            if body.name == name:
                return body
        raise ValueError(f"name: no body {name!r}, expected one of {[b.name for b in self.bodies]}")

    def joint(self, name: str) -> JointGroundTruth:
        """The joint named ``name``.

        Raises:
            ValueError: if there is no such joint.
        """
        for joint in self.joints:
            if joint.name == name:
                return joint
        raise ValueError(
            f"name: no joint {name!r}, expected one of {[j.name for j in self.joints]}"
        )

    def body_for_label(self, label: int) -> BodyGroundTruth | None:
        """Maps a label-image value (a body index) to the body it shows.

        Returns:
            The body, or None when the label belongs to no body of this object
            (another model, the background, or Drake's reserved labels).
        """
        label = int(label)
        for body in self.bodies:
            if body.body_index == label:
                return body
        return None

    def label_names(self) -> dict[int, str]:
        """The map from label value (body index) to body name."""
        return {body.body_index: body.name for body in self.bodies}

    def movable_bodies(self) -> tuple[BodyGroundTruth, ...]:
        """The bodies not welded to the world."""
        return tuple(body for body in self.bodies if not body.fixed_to_world)

    def joints_of_type(self, joint_type: str) -> tuple[JointGroundTruth, ...]:
        """The joints whose ``type`` is ``joint_type``."""
        return tuple(joint for joint in self.joints if joint.type == joint_type)

    def body_mask(self, label_image: np.ndarray, name: str) -> np.ndarray:
        """The boolean mask of pixels showing the body named ``name``.

        Args:
            label_image: (H, W) or (H, W, 1) integer label image.
            name: a body name.

        Raises:
            ValueError: if the image is not 2-D or the name is unknown.
        """
        image = np.asarray(label_image)
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim != 2:
            raise ValueError(f"label_image: expected shape (H, W), got {image.shape}")
        return image == self.body(name).body_index


def _joint_type(joint) -> str:
    if isinstance(joint, RevoluteJoint):
        return "revolute"
    if isinstance(joint, PrismaticJoint):
        return "prismatic"
    if isinstance(joint, WeldJoint):
        return "rigid"
    return "disconnected"


def compute_ground_truth(
    name: str,
    plant: MultibodyPlant,
    context: Context,
    model_instances: Sequence[ModelInstanceIndex],
) -> ObjectGroundTruth:
    """Reads the ground truth of the given model instances.

    Args:
        name: the object's name, stored in the result.
        plant: a finalized plant holding the instances.
        context: the plant's context (or the diagram's plant subcontext).
        model_instances: the object's model instances.

    Returns:
        The bodies and joints at the context's configuration, in the world.

    Raises:
        ValueError: if the plant is not finalized or an instance is not in it.
    """
    if not plant.is_finalized():
        raise ValueError("plant: expected a finalized MultibodyPlant, got one still being built")
    instances = list(model_instances)
    for instance in instances:
        if not 0 <= int(instance) < plant.num_model_instances():
            raise ValueError(
                f"model_instances: {instance} is not a model instance of this plant "
                f"(it has {plant.num_model_instances()})"
            )
    welded = {int(b.index()) for b in plant.GetBodiesWeldedTo(plant.world_body())}
    bodies = []
    joints = []
    for instance in instances:
        model = plant.GetModelInstanceName(instance)
        for index in plant.GetBodyIndices(instance):
            body = plant.get_body(index)
            bodies.append(
                BodyGroundTruth(
                    name=body.name(),
                    model=model,
                    body_index=int(index),
                    X_WB=plant.EvalBodyPoseInWorld(context, body).GetAsMatrix4(),
                    fixed_to_world=int(index) in welded,
                )
            )
        for index in plant.GetJointIndices(instance):
            joint = plant.get_joint(index)
            kind = _joint_type(joint)
            axis_W = np.full(3, np.nan)
            point_W = np.full(3, np.nan)
            lower, upper, q = -math.inf, math.inf, math.nan
            if kind in ("revolute", "prismatic"):
                X_WF = joint.frame_on_parent().CalcPoseInWorld(context)
                axis_F = joint.revolute_axis() if kind == "revolute" else joint.translation_axis()
                axis_W = X_WF.rotation().multiply(np.asarray(axis_F, dtype=float))
                axis_W = axis_W / np.linalg.norm(axis_W)
                point_W = X_WF.translation()
                lower = float(joint.position_lower_limits()[0])
                upper = float(joint.position_upper_limits()[0])
                q = float(joint.GetOnePosition(context))
            joints.append(
                JointGroundTruth(
                    name=joint.name(),
                    type=kind,
                    drake_type=joint.type_name(),
                    parent=joint.parent_body().name(),
                    child=joint.child_body().name(),
                    axis_W=axis_W,
                    point_W=point_W,
                    lower=lower,
                    upper=upper,
                    q=q,
                )
            )
    return ObjectGroundTruth(name=name, bodies=tuple(bodies), joints=tuple(joints))
