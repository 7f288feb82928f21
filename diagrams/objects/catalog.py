"""The object catalog: named parametric objects and user-supplied model files.

``get_object(name_or_path, **params)`` returns a :class:`CatalogObject`; its
``add_to_plant`` parses the object into a MultibodyPlant (static bodies welded to
the world, nothing finalized) and its ``ground_truth`` reads the true bodies and
joints back from the plant (for tests, benchmarks and evaluation only).
"""

from __future__ import annotations

import inspect
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, WeldJoint
from pydrake.systems.framework import Context

from diagrams.objects.ground_truth import ObjectGroundTruth, compute_ground_truth

__all__ = [
    "CatalogObject",
    "ModelText",
    "get_object",
    "object_names",
    "register",
]

#: One SDFormat model to parse: (model name, SDFormat text).
ModelText = tuple[str, str]

#: Builds the SDFormat models of an object from (model name, X_WO).
ModelBuilder = Callable[[str, RigidTransform], list[ModelText]]

_REGISTRY: dict[str, Callable[..., CatalogObject]] = {}

_MODEL_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")

#: The project's models package, registered in every parser made here.
_PACKAGE_XML = Path(__file__).resolve().parent.parent / "models" / "package.xml"


def _parser(plant: MultibodyPlant) -> Parser:
    parser = Parser(plant)
    if _PACKAGE_XML.is_file() and not parser.package_map().Contains("ipm_models"):
        parser.package_map().AddPackageXml(str(_PACKAGE_XML))
    return parser


def _check_model_name(model_name: str) -> None:
    if not isinstance(model_name, str) or not _MODEL_NAME.match(model_name):
        raise ValueError(
            f"model_name: expected a name of letters, digits, '_' or '-', got {model_name!r}"
        )


@dataclass(frozen=True, kw_only=True)
class CatalogObject:
    """An object that can be added to a MultibodyPlant, with its ground truth.

    Attributes:
        name: the catalog name (or the file path for a user model).
        default_pose: X_WO, the model frame's default pose on the table.
        params: the parameters the object was made with (sizes in metres,
            masses in kg, angles in radians).
        description: what the object is and how it is scaled.
        builder: writes the object's SDFormat models (None for a user file).
        file_path: the user model file (None for a generated object).
        default_positions: joint name -> default position (rad or m) set on the
            main model after parsing (e.g. a laptop screen opened 115 degrees).
        hook_points: handle name -> (body name, p_BH): the point, in the body
            frame (metres), behind a bar handle where the fingertip sphere's
            centre fits to pull. Ground truth for scripted pushes in benchmarks
            and tests only.
        joint_friction: joint name -> dry friction limit, N m (revolute) or N
            (prismatic), of joints of the main model that hold their position by
            friction (Drake's joints have none; the station adds
            :class:`systems.joint_friction.JointStiction` for them).
    """

    name: str
    default_pose: RigidTransform
    params: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    builder: ModelBuilder | None = None
    file_path: Path | None = None
    default_positions: Mapping[str, float] = field(default_factory=dict)
    hook_points: Mapping[str, tuple[str, tuple[float, float, float]]] = field(default_factory=dict)
    joint_friction: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "params", MappingProxyType(dict(self.params)))
        object.__setattr__(
            self, "default_positions", MappingProxyType(dict(self.default_positions))
        )
        object.__setattr__(self, "hook_points", MappingProxyType(dict(self.hook_points)))
        object.__setattr__(self, "joint_friction", MappingProxyType(dict(self.joint_friction)))
        for joint_name, tau in self.joint_friction.items():
            if not (isinstance(tau, int | float) and math.isfinite(tau) and tau > 0):
                raise ValueError(
                    f"joint_friction[{joint_name!r}]: expected a positive friction limit "
                    f"(N m or N), got {tau!r}"
                )
        if (self.builder is None) == (self.file_path is None):
            raise ValueError("builder, file_path: expected exactly one of them to be set")

    def default_model_name(self) -> str:
        """The main model instance's name when ``add_to_plant`` gets none."""
        if self.file_path is not None:
            return self.file_path.stem
        return self.name

    def model_texts(
        self, *, X_WO: RigidTransform | None = None, model_name: str | None = None
    ) -> list[ModelText]:
        """The SDFormat text of each model of a generated object.

        Raises:
            ValueError: for a user-file object (it has no generated text) or a bad name.
        """
        if self.builder is None:
            raise ValueError(f"{self.name}: a user model file has no generated SDFormat text")
        model_name = self.default_model_name() if model_name is None else model_name
        _check_model_name(model_name)
        return self.builder(model_name, self.default_pose if X_WO is None else X_WO)

    def add_to_plant(
        self,
        plant: MultibodyPlant,
        *,
        X_WO: RigidTransform | None = None,
        model_name: str | None = None,
    ) -> list[ModelInstanceIndex]:
        """Parses the object into ``plant`` (not finalized).

        Static bodies are welded to the world; free bodies get X_WO-relative
        default poses.

        Args:
            plant: a MultibodyPlant still being built (registered with a
                SceneGraph for its geometry to render).
            X_WO: the model frame's pose in the world; ``default_pose`` if None.
            model_name: the main model instance's name (distractors get it as a
                prefix); must be unique in the plant.

        Returns:
            The object's model instances, the main one first.

        Raises:
            ValueError: if the plant is finalized, the name is bad or taken, or
                a file fails to parse (the parser's message is carried).
        """
        if plant.is_finalized():
            raise ValueError("plant: expected a plant still being built, got a finalized one")
        if model_name is not None:
            _check_model_name(model_name)
        if self.file_path is not None:
            return self._add_file(plant, X_WO, model_name)
        instances = []
        for name, text in self.model_texts(X_WO=X_WO, model_name=model_name):
            if plant.HasModelInstanceNamed(name):
                raise ValueError(f"model_name: the plant already has a model named {name!r}")
            try:
                instances += _parser(plant).AddModelsFromString(text, "sdf")
            except RuntimeError as e:
                raise ValueError(f"{self.name}: Drake failed to parse model {name!r}: {e}") from e
        for joint_name, q in self.default_positions.items():
            plant.GetJointByName(joint_name, instances[0]).set_default_positions([float(q)])
        return instances

    def _add_file(
        self, plant: MultibodyPlant, X_WO: RigidTransform | None, model_name: str | None
    ) -> list[ModelInstanceIndex]:
        path = self.file_path
        name = model_name if model_name is not None else self.default_model_name()
        if model_name is not None and plant.HasModelInstanceNamed(name):
            raise ValueError(f"model_name: the plant already has a model named {name!r}")
        try:
            if X_WO is None and model_name is None:
                return list(_parser(plant).AddModels(str(path)))
            parser = _parser(plant)
            parser.SetAutoRenaming(True)
            instances = list(parser.AddModels(str(path)))
        except RuntimeError as e:
            raise ValueError(f"file {path}: Drake failed to parse it: {e}") from e
        # The parsed model is renamed and re-posed in place. (Wrapping the file
        # in a merge-include would break its relative URIs, and Drake aborts
        # on a merged URDF that joins the world.)
        if model_name is not None:
            for k, instance in enumerate(instances):
                plant.RenameModelInstance(instance, name if k == 0 else f"{name}_{k}")
        if X_WO is not None:
            _repose(plant, instances, X_WO, path)
        return instances

    def ground_truth(
        self,
        plant: MultibodyPlant,
        context: Context,
        model_instances: list[ModelInstanceIndex],
    ) -> ObjectGroundTruth:
        """The true bodies and joints in the world at the context's configuration.

        Args:
            plant: the finalized plant the object was added to.
            context: the plant's context.
            model_instances: what ``add_to_plant`` returned.

        Raises:
            ValueError: if the plant is not finalized or an instance is unknown.
        """
        return compute_ground_truth(self.name, plant, context, model_instances)


def _repose(
    plant: MultibodyPlant,
    instances: list[ModelInstanceIndex],
    X_WO: RigidTransform,
    path: Path,
) -> None:
    """Moves freshly parsed models by X_WO: world welds are re-made, free bodies re-posed."""
    world = plant.world_body().index()
    children = set()
    for index in plant.GetJointIndices():
        children.add(plant.get_joint(index).child_body().index())
    for instance in instances:
        for index in plant.GetJointIndices(instance):
            joint = plant.get_joint(index)
            if joint.parent_body().index() != world:
                continue
            if not isinstance(joint, WeldJoint):
                raise ValueError(
                    f"X_WO: {path} joins the world with the {joint.type_name()} joint "
                    f"{joint.name()!r}; only welded or free models can be re-posed"
                )
            X_WF = joint.frame_on_parent().GetFixedPoseInBodyFrame()
            X_CM = joint.frame_on_child().GetFixedPoseInBodyFrame()
            X_WC = X_WF @ joint.X_FM() @ X_CM.inverse()
            name, child = joint.name(), joint.child_body()
            plant.RemoveJoint(joint)
            plant.AddJoint(WeldJoint(name, plant.world_frame(), child.body_frame(), X_WO @ X_WC))
        for index in plant.GetBodyIndices(instance):
            if index not in children:
                body = plant.get_body(index)
                plant.SetDefaultFloatingBaseBodyPose(
                    body, X_WO @ plant.GetDefaultFloatingBaseBodyPose(body)
                )


def register(name: str) -> Callable[[Callable[..., CatalogObject]], Callable[..., CatalogObject]]:
    """Decorator adding an object factory ``f(**params) -> CatalogObject`` to the catalog."""

    def wrap(factory):
        if name in _REGISTRY:
            raise ValueError(f"name: {name!r} is already registered")
        _REGISTRY[name] = factory
        return factory

    return wrap


def object_names() -> list[str]:
    """The catalog's object names, sorted."""
    return sorted(_REGISTRY)


def _looks_like_path(text: str) -> bool:
    return "/" in text or "\\" in text or text.lower().endswith((".sdf", ".urdf", ".xml"))


def get_object(name_or_path: str | os.PathLike, **params) -> CatalogObject:
    """Returns a catalog object by name, or a user SDFormat/URDF file.

    Args:
        name_or_path: a name from :func:`object_names` or a path to a ``.sdf``
            or ``.urdf`` file.
        **params: the object's keyword parameters (see each factory's
            docstring; sizes in metres).

    Raises:
        ValueError: for an unknown name (the message lists the known ones), a
            parameter the object does not take, a bad parameter value, or a path
            that does not exist or fails to parse.
    """
    if isinstance(name_or_path, os.PathLike):
        name_or_path = os.fspath(name_or_path)
    if not isinstance(name_or_path, str):
        raise ValueError(
            f"name_or_path: expected a name or a path, got {type(name_or_path).__name__}"
        )
    factory = _REGISTRY.get(name_or_path)
    if factory is not None:
        accepted = inspect.signature(factory).parameters
        unknown = sorted(set(params) - set(accepted))
        if unknown:
            raise ValueError(
                f"params: object {name_or_path!r} takes no parameter(s) {unknown}; "
                f"it takes {sorted(accepted)}"
            )
        return factory(**params)
    if _looks_like_path(name_or_path) or Path(name_or_path).exists():
        return _file_object(Path(name_or_path), params)
    raise ValueError(
        f"name_or_path: unknown object {name_or_path!r}; expected a file path or one of "
        f"{object_names()}"
    )


def _file_object(path: Path, params: Mapping[str, Any]) -> CatalogObject:
    if params:
        raise ValueError(f"params: a model file takes no parameters, got {sorted(params)}")
    path = path.expanduser().resolve()
    if not path.is_file():
        raise ValueError(f"name_or_path: the model file {path} does not exist")
    if path.suffix.lower() not in (".sdf", ".urdf"):
        raise ValueError(f"name_or_path: expected a .sdf or .urdf file, got {path}")
    # Parse once into a scratch plant so a broken file fails here, with the
    # parser's message, rather than deep inside a station build.
    try:
        scratch = MultibodyPlant(0.0)
        _parser(scratch).AddModels(str(path))
    except RuntimeError as e:
        raise ValueError(f"name_or_path: Drake failed to parse {path}: {e}") from e
    return CatalogObject(
        name=str(path),
        default_pose=RigidTransform(),
        description=f"user model file {path}",
        file_path=path,
    )
