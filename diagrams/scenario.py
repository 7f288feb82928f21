"""The station's scenario: plant settings, arm posture, objects and camera, loadable from YAML.

Every class here is a keyword-only dataclass whose fields carry units in their names or
comments, so that a scenario file reads like the world it describes::

    time_step_s: 0.002
    contact_model: hydroelastic_with_fallback
    objects:
      - name: laptop
        pose: [0.6, 0.0, 0.0, 0.0, 0.0, 90.0]
    camera:
      width: 160
      height: 120

Load one with :func:`load_scenario` (which checks the values and turns every bad field into a
``ValueError`` naming it) or directly with ``pydrake.common.yaml.yaml_load_typed``; write one
with :func:`dump_scenario`.
"""

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

__all__ = [
    "CONTACT_MODELS",
    "DEFAULT_COMPLIANCES",
    "DISCRETE_CONTACT_APPROXIMATIONS",
    "LABEL_IMAGE_MODES",
    "CameraConfig",
    "ObjectPlacement",
    "Scenario",
    "dump_scenario",
    "load_scenario",
]

#: Contact models accepted by ``MultibodyPlantConfig.contact_model``.
CONTACT_MODELS = ("point", "hydroelastic", "hydroelastic_with_fallback")
#: Discrete solvers accepted by ``MultibodyPlantConfig.discrete_contact_approximation``.
DISCRETE_CONTACT_APPROXIMATIONS = ("sap", "similar", "lagged", "tamsi")

#: How the camera's label image is rendered (``CameraConfig.label_image``).
LABEL_IMAGE_MODES = ("sampled", "on_demand")
#: Hydroelastic compliance types accepted by SceneGraph's default proximity properties.
DEFAULT_COMPLIANCES = ("compliant", "rigid", "undefined")

#: Initial arm posture (degrees): the fingertip points straight down at about (0.35, 0, 0.55) m,
#: 0.55 m above the table, behind the objects around (0.6, 0, 0) and inside the default
#: camera's view.
DEFAULT_ARM_Q0_DEG = (0.0, -6.6, 0.0, -101.8, 0.0, 84.8, 0.0)


@dataclass(kw_only=True)
class CameraConfig:
    """A rendered RGB-D camera (color, 32-bit depth in metres and label images).

    The camera looks from ``position_m`` at ``target_m`` with world +z up in the image
    (Drake's camera frame: +z forward, +x right, +y down).
    """

    name: str = "camera0"  #: camera name; its ports are "{name}.rgb_image" etc.
    width: int = 640  #: image width, pixels
    height: int = 480  #: image height, pixels
    fps: float = 30.0  #: image rate, frames per second
    fov_y_deg: float = 45.0  #: vertical field of view, degrees
    position_m: list[float] = field(default_factory=lambda: [0.6, -0.8, 0.75])  #: p_WC, m
    target_m: list[float] = field(default_factory=lambda: [0.6, 0.0, 0.05])  #: look-at, m
    clipping_near_m: float = 0.05  #: renderer near clipping plane, m
    clipping_far_m: float = 5.0  #: renderer far clipping plane, m
    depth_min_m: float = 0.1  #: closest measured depth, m (closer reads as 0)
    depth_max_m: float = 3.0  #: farthest measured depth, m (farther reads as +inf)
    #: how the label image is made: "sampled" (default) renders it at every camera tick
    #: with the color and depth images, like them held until the next tick; "on_demand"
    #: renders it only when the ``{name}.label_image`` port is evaluated, at the current
    #: configuration (nothing is rendered for it when nobody reads it: about a third less
    #: rendering; see benchmarks/station_rtf.py). One of LABEL_IMAGE_MODES.
    label_image: str = "sampled"

    def validate(self, prefix: str = "camera") -> None:
        """Raise ``ValueError`` naming the first bad field (``prefix.field``)."""
        _check(
            bool(self.name) and "." not in self.name,
            f"{prefix}.name",
            self.name,
            "a non-empty name without '.'",
        )
        _check(
            _is_int(self.width) and self.width > 0,
            f"{prefix}.width",
            self.width,
            "a positive integer (pixels)",
        )
        _check(
            _is_int(self.height) and self.height > 0,
            f"{prefix}.height",
            self.height,
            "a positive integer (pixels)",
        )
        _check(
            _finite(self.fps) and self.fps > 0,
            f"{prefix}.fps",
            self.fps,
            "a positive rate (frames per second)",
        )
        _check(
            _finite(self.fov_y_deg) and 0 < self.fov_y_deg < 180,
            f"{prefix}.fov_y_deg",
            self.fov_y_deg,
            "an angle in (0, 180) degrees",
        )
        _check(
            _vector(self.position_m, 3),
            f"{prefix}.position_m",
            self.position_m,
            "3 finite numbers (m)",
        )
        _check(
            _vector(self.target_m, 3), f"{prefix}.target_m", self.target_m, "3 finite numbers (m)"
        )
        forward = [t - p for t, p in zip(self.target_m, self.position_m, strict=True)]
        norm = math.sqrt(sum(f * f for f in forward))
        _check(
            norm > 1e-6, f"{prefix}.target_m", self.target_m, "a point different from position_m"
        )
        _check(
            math.hypot(forward[0], forward[1]) > 1e-3 * norm,
            f"{prefix}.target_m",
            self.target_m,
            "a look direction that is not vertical (world z is image up)",
        )
        _check(
            _finite(self.clipping_near_m) and 0 < self.clipping_near_m,
            f"{prefix}.clipping_near_m",
            self.clipping_near_m,
            "a positive distance (m)",
        )
        _check(
            _finite(self.clipping_far_m) and self.clipping_far_m > self.clipping_near_m,
            f"{prefix}.clipping_far_m",
            self.clipping_far_m,
            "a distance beyond clipping_near_m (m)",
        )
        _check(
            _finite(self.depth_min_m) and self.depth_min_m >= self.clipping_near_m,
            f"{prefix}.depth_min_m",
            self.depth_min_m,
            "a distance >= clipping_near_m (m)",
        )
        _check(
            _finite(self.depth_max_m)
            and self.depth_min_m < self.depth_max_m <= self.clipping_far_m,
            f"{prefix}.depth_max_m",
            self.depth_max_m,
            "a distance in (depth_min_m, clipping_far_m] (m)",
        )
        _check(
            self.label_image in LABEL_IMAGE_MODES,
            f"{prefix}.label_image",
            self.label_image,
            f"one of {LABEL_IMAGE_MODES}",
        )


@dataclass(kw_only=True)
class ObjectPlacement:
    """One object of the catalog (``diagrams.objects``) placed on the table."""

    name: str = ""  #: catalog name (see ``diagrams.objects.object_names()``) or a model file path
    #: pose X_WO as [x_m, y_m, z_m, roll_deg, pitch_deg, yaw_deg] (fixed-axis roll-pitch-yaw);
    #: None places the object at its catalog default pose.
    pose: list[float] | None = None
    #: keyword parameters of the catalog object (sizes in m, angles in degrees, ...)
    params: dict[str, float | int | bool | str] = field(default_factory=dict)
    #: model instance name in the plant; None uses the catalog name (set it to place two
    #: copies of one object).
    model_name: str | None = None

    def validate(self, prefix: str = "objects[0]") -> None:
        """Raise ``ValueError`` naming the first bad field (``prefix.field``)."""
        _check(
            isinstance(self.name, str) and self.name.strip() != "",
            f"{prefix}.name",
            self.name,
            "a catalog object name or a model file path",
        )
        if self.pose is not None:
            _check(
                _vector(self.pose, 6),
                f"{prefix}.pose",
                self.pose,
                "6 finite numbers [x_m, y_m, z_m, roll_deg, pitch_deg, yaw_deg]",
            )
        _check(
            isinstance(self.params, dict) and all(isinstance(k, str) for k in self.params),
            f"{prefix}.params",
            self.params,
            "a mapping from parameter names to values",
        )
        if self.model_name is not None:
            _check(
                isinstance(self.model_name, str) and self.model_name.strip() != "",
                f"{prefix}.model_name",
                self.model_name,
                "a non-empty name or null",
            )


@dataclass(kw_only=True)
class Scenario:
    """Everything :func:`diagrams.station.MakeStation` needs to build a station.

    The plant defaults (2 ms steps, SAP, hydroelastic contact with compliant objects on a
    rigid table) were measured to keep objects at rest on the table and to push stably with
    the fingertip sphere; with point contact a flat box resting on the table touches it at a
    single point, rocks and sinks by about 1 cm.
    """

    time_step_s: float = 0.002  #: discrete MultibodyPlant period, s
    contact_model: str = "hydroelastic_with_fallback"  #: one of CONTACT_MODELS
    discrete_contact_approximation: str = "sap"  #: one of DISCRETE_CONTACT_APPROXIMATIONS
    #: hydroelastic compliance given to every collision geometry whose model does not say
    #: (the catalog objects): one of DEFAULT_COMPLIANCES. The table and floor are rigid,
    #: the fingertip compliant. Ignored by point contact.
    default_compliance: str = "compliant"
    #: hydroelastic modulus of those geometries, Pa
    default_hydroelastic_modulus_pa: float = 1.0e7
    #: initial arm joint positions iiwa_joint_1..7, degrees (well above the table, behind
    #: the objects)
    arm_q0_deg: list[float] = field(default_factory=lambda: list(DEFAULT_ARM_Q0_DEG))
    objects: list[ObjectPlacement] = field(default_factory=list)  #: objects on the table
    camera: CameraConfig = field(default_factory=CameraConfig)  #: the RGB-D camera
    meshcat: bool = False  #: start a Meshcat visualizer when MakeStation gets none
    random_seed: int = 0  #: seed for every random choice made from this scenario

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        _check(
            _finite(self.time_step_s) and 0 < self.time_step_s <= 0.05,
            "time_step_s",
            self.time_step_s,
            "a discrete time step in (0, 0.05] s",
        )
        _check(
            self.contact_model in CONTACT_MODELS,
            "contact_model",
            self.contact_model,
            f"one of {CONTACT_MODELS}",
        )
        _check(
            self.discrete_contact_approximation in DISCRETE_CONTACT_APPROXIMATIONS,
            "discrete_contact_approximation",
            self.discrete_contact_approximation,
            f"one of {DISCRETE_CONTACT_APPROXIMATIONS}",
        )
        _check(
            self.default_compliance in DEFAULT_COMPLIANCES,
            "default_compliance",
            self.default_compliance,
            f"one of {DEFAULT_COMPLIANCES}",
        )
        _check(
            _finite(self.default_hydroelastic_modulus_pa)
            and self.default_hydroelastic_modulus_pa > 0,
            "default_hydroelastic_modulus_pa",
            self.default_hydroelastic_modulus_pa,
            "a positive modulus (Pa)",
        )
        _check(
            _vector(self.arm_q0_deg, 7),
            "arm_q0_deg",
            self.arm_q0_deg,
            "7 finite joint angles (degrees)",
        )
        _check(isinstance(self.objects, list), "objects", self.objects, "a list of placements")
        for i, placement in enumerate(self.objects):
            _check(
                isinstance(placement, ObjectPlacement),
                f"objects[{i}]",
                placement,
                "an ObjectPlacement",
            )
            placement.validate(prefix=f"objects[{i}]")
        _check(isinstance(self.camera, CameraConfig), "camera", self.camera, "a CameraConfig")
        self.camera.validate(prefix="camera")
        _check(isinstance(self.meshcat, bool), "meshcat", self.meshcat, "true or false")
        _check(
            _is_int(self.random_seed) and self.random_seed >= 0,
            "random_seed",
            self.random_seed,
            "a non-negative integer",
        )


def load_scenario(path_or_text: str | Path) -> Scenario:
    """Load and check a :class:`Scenario` from a YAML file or YAML text.

    Fields left out keep their defaults.

    Args:
        path_or_text: a path to a YAML file (a ``Path``, or a string naming an existing file
            or ending in ``.yaml``/``.yml``), or the YAML text itself.

    Returns:
        The scenario, validated.

    Raises:
        ValueError: the YAML is malformed, a field is unknown or has the wrong type, or a
            value is out of range; the message names the field.
        OSError: the file cannot be read.
    """
    if isinstance(path_or_text, Path):
        is_file = True
    elif isinstance(path_or_text, str):
        stripped = path_or_text.strip()
        is_file = "\n" not in stripped and (
            stripped.endswith((".yaml", ".yml")) or Path(stripped).is_file()
        )
    else:
        raise ValueError(
            f"path_or_text: expected a YAML file path or YAML text, got "
            f"{type(path_or_text).__name__} {path_or_text!r}"
        )
    if is_file:
        path = Path(path_or_text)
        text = path.read_text(encoding="utf-8")  # raises OSError naming the file
        where = str(path)
    else:
        text = path_or_text
        where = "scenario text"
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"{where}: malformed YAML: {e}") from e
    if raw is None:
        scenario = Scenario()
    elif not isinstance(raw, dict):
        raise ValueError(
            f"{where}: expected a mapping of Scenario fields at the top level, "
            f"got {type(raw).__name__} {raw!r}"
        )
    else:
        try:
            scenario = yaml_load_typed(schema=Scenario, data=text)
        except Exception as e:  # drake's loader raises RuntimeError, ValueError, AssertionError
            bad = _find_bad_field(raw, Scenario, "") or "?"
            raise ValueError(f"{where}: bad scenario field '{bad}': {e}") from e
    try:
        scenario.validate()
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from e
    return scenario


def dump_scenario(scenario: Scenario, path: str | Path | None = None) -> str:
    """Return ``scenario`` as YAML text (loadable by :func:`load_scenario`).

    Args:
        scenario: the scenario to write.
        path: if given, the text is also written there.

    Returns:
        The YAML text.
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    text = yaml.safe_dump(dataclasses.asdict(scenario), sort_keys=False, default_flow_style=None)
    if path is not None:
        Path(path).write_text(text, encoding="utf-8")
    return text


def _check(ok: bool, name: str, value: object, expected: str) -> None:
    if not ok:
        raise ValueError(f"{name}: got {value!r}, expected {expected}")


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _vector(x: object, n: int) -> bool:
    return isinstance(x, (list, tuple)) and len(x) == n and all(_finite(v) for v in x)


def _find_bad_field(raw: object, schema: type, prefix: str) -> str | None:
    """Return the dotted path of the first field of ``raw`` that ``schema`` rejects, if any.

    ``raw`` is the plain YAML data; each primitive field is re-checked on its own with
    ``yaml_load_typed`` so the conversions are exactly Drake's.
    """
    if not isinstance(raw, dict):
        return prefix or "<root>"
    types = typing.get_type_hints(schema)
    for key, value in raw.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        if key not in types:
            return path
        field_type = types[key]
        if dataclasses.is_dataclass(field_type):
            sub = _find_bad_field(value, field_type, path)
            if sub is not None:
                return sub
            continue
        args = typing.get_args(field_type)
        if typing.get_origin(field_type) is list and args and dataclasses.is_dataclass(args[0]):
            if not isinstance(value, list):
                return path
            for i, item in enumerate(value):
                sub = _find_bad_field(item, args[0], f"{path}[{i}]")
                if sub is not None:
                    return sub
            continue
        try:
            yaml_load_typed(schema=schema, data=yaml.safe_dump({key: value}))
        except Exception:
            return path
    return None
