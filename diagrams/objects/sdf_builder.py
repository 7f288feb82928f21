"""A small SDFormat writer for the catalog's primitive-geometry objects.

Objects are described as :class:`LinkSpec` (a rigid body made of boxes and
cylinders) and :class:`JointSpec` (revolute, prismatic or fixed), all posed in
the object's model frame ``O``. :func:`model_sdf` turns them into an SDFormat
1.9 string whose model frame sits at ``X_WO`` in the world, so Drake's parser
places every link at its world pose and sets the default pose of free bodies.

Visuals carry a procedural texture through ``<drake:diffuse_map>`` (an absolute
``file://`` URI, because the string has no directory of its own). Large faces
are tiled into several visual boxes so that each tile shows the whole texture
at roughly the same scale: a texture stretched over a long link would lose its
corners in one direction. Collision geometry is one primitive per part, with
Coulomb friction in its proximity properties.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from diagrams.objects.textures import texture_uri

__all__ = [
    "DEFAULT_TILE_M",
    "Box",
    "Cylinder",
    "Friction",
    "JointSpec",
    "LinkSpec",
    "model_sdf",
    "pose",
]

#: The side of one textured visual tile, in metres (see the module docstring).
DEFAULT_TILE_M = 0.05


def pose(xyz: Sequence[float] = (0.0, 0.0, 0.0), rpy: Sequence[float] = (0.0, 0.0, 0.0)):
    """Returns the RigidTransform for a translation (m) and roll-pitch-yaw (rad)."""
    return RigidTransform(RollPitchYaw(np.asarray(rpy, dtype=float)), np.asarray(xyz, dtype=float))


def _pose_text(X: RigidTransform) -> str:
    xyz = X.translation()
    rpy = RollPitchYaw(X.rotation()).vector()
    return " ".join(f"{v:.9g}" for v in (*xyz, *rpy))


@dataclass(frozen=True, kw_only=True)
class Friction:
    """Per-part friction, where the model's coefficients (:func:`model_sdf`) do not fit.

    E.g. a free cabinet standing on low-friction glides (``diagrams.objects.scenes.drawers``).
    Drake combines the coefficients of two touching geometries as ``2 a b / (a + b)``.

    Attributes:
        mu_static, mu_dynamic: Coulomb friction coefficients (dimensionless); the
            discrete plant uses only ``mu_dynamic``.
    """

    mu_static: float
    mu_dynamic: float

    def __post_init__(self):
        if not (0 <= self.mu_dynamic <= self.mu_static and math.isfinite(self.mu_static)):
            raise ValueError(
                "mu_static, mu_dynamic: expected 0 <= mu_dynamic <= mu_static (finite), got "
                f"{self.mu_static}, {self.mu_dynamic}"
            )


@dataclass(frozen=True, kw_only=True)
class Box:
    """A box part of a link.

    Attributes:
        size: the box's edge lengths along its own x, y, z axes, metres.
        X_LG: the box centre's pose in the link frame.
        texture: the texture name (a PNG under ``diagrams/models/textures``) or
            None for a plain colour.
        rgba: the diffuse colour (multiplies the texture when there is one).
        collision: whether the part also gets collision geometry.
        tile_m: the side of the visual tiles, metres; 0 disables tiling.
        friction: the collision geometry's own friction, or None for the model's.
    """

    size: tuple[float, float, float]
    X_LG: RigidTransform = field(default_factory=RigidTransform)
    texture: str | None = None
    rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    collision: bool = True
    tile_m: float = DEFAULT_TILE_M
    friction: Friction | None = None

    def __post_init__(self):
        if len(self.size) != 3 or not all(s > 0 and math.isfinite(s) for s in self.size):
            raise ValueError(f"size: expected three positive lengths in metres, got {self.size}")

    def volume(self) -> float:
        """The box's volume, m^3."""
        return float(np.prod(self.size))

    def inertia_about_centre(self, mass: float) -> np.ndarray:
        """The 3x3 rotational inertia about the centre in the box frame, kg m^2."""
        a, b, c = self.size
        return mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])

    def tiles(self) -> list[tuple[tuple[float, float, float], RigidTransform]]:
        """Splits the box along its two longest edges into near-square tiles.

        Returns:
            (size, X_LT) pairs of the tile boxes in the link frame; their union is
            the box.
        """
        if self.tile_m <= 0:
            return [(tuple(self.size), self.X_LG)]
        order = np.argsort(self.size)
        counts = [1, 1, 1]
        for axis in order[1:]:
            counts[axis] = max(1, int(round(self.size[axis] / self.tile_m)))
        sizes = tuple(self.size[i] / counts[i] for i in range(3))
        tiles = []
        for i in range(counts[0]):
            for j in range(counts[1]):
                for k in range(counts[2]):
                    offset = [
                        -self.size[a] / 2 + (idx + 0.5) * sizes[a]
                        for a, idx in zip(range(3), (i, j, k), strict=True)
                    ]
                    tiles.append((sizes, self.X_LG @ RigidTransform(np.array(offset))))
        return tiles


@dataclass(frozen=True, kw_only=True)
class Cylinder:
    """A cylinder part of a link (axis along its own z).

    Attributes:
        radius: metres.
        length: metres.
        X_LG: the cylinder centre's pose in the link frame.
        texture: texture name or None.
        rgba: diffuse colour.
        collision: whether the part also gets collision geometry.
        friction: the collision geometry's own friction, or None for the model's.
    """

    radius: float
    length: float
    X_LG: RigidTransform = field(default_factory=RigidTransform)
    texture: str | None = None
    rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    collision: bool = True
    friction: Friction | None = None

    def __post_init__(self):
        if not (self.radius > 0 and self.length > 0):
            raise ValueError(
                f"radius, length: expected positive metres, got {self.radius}, {self.length}"
            )

    def volume(self) -> float:
        """The cylinder's volume, m^3."""
        return math.pi * self.radius**2 * self.length

    def inertia_about_centre(self, mass: float) -> np.ndarray:
        """The 3x3 rotational inertia about the centre in the cylinder frame, kg m^2."""
        r, h = self.radius, self.length
        ixx = mass * (3 * r * r + h * h) / 12.0
        return np.diag([ixx, ixx, mass * r * r / 2.0])


@dataclass(frozen=True, kw_only=True)
class LinkSpec:
    """One rigid body of a catalog object.

    Attributes:
        name: the link (body) name, unique in the model.
        X_OL: the link frame's pose in the model frame O.
        mass: total mass, kg, spread over the parts in proportion to volume.
        parts: the boxes and cylinders making up the body.
        welded_to_world: if True the link gets a fixed joint to the world.
    """

    name: str
    X_OL: RigidTransform = field(default_factory=RigidTransform)
    mass: float = 0.1
    parts: tuple[Box | Cylinder, ...] = ()
    welded_to_world: bool = False

    def __post_init__(self):
        if not self.parts:
            raise ValueError(f"parts: link {self.name!r} needs at least one part, got none")
        if not self.mass > 0:
            raise ValueError(f"mass: expected a positive mass in kg, got {self.mass}")


@dataclass(frozen=True, kw_only=True)
class JointSpec:
    """A joint between two links of one model.

    Attributes:
        name: the joint name.
        type: "revolute", "prismatic" or "fixed".
        parent: the parent link name.
        child: the child link name.
        X_OJ: the joint frame's pose in the model frame O (its origin is on a
            revolute axis).
        axis_O: the axis direction in the model frame (need not be unit).
        lower, upper: position limits, rad or m.
        damping: viscous damping, N m s/rad or N s/m.
        spring_stiffness: a torsion spring on a revolute joint, N m/rad (0: none).
        spring_reference: the spring's rest position, rad.
    """

    name: str
    type: str
    parent: str
    child: str
    X_OJ: RigidTransform = field(default_factory=RigidTransform)
    axis_O: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = -math.pi
    upper: float = math.pi
    damping: float = 0.05
    spring_stiffness: float = 0.0
    spring_reference: float = 0.0

    def __post_init__(self):
        if self.spring_stiffness < 0:
            raise ValueError(
                f"spring_stiffness: expected >= 0 N m/rad, got {self.spring_stiffness}"
            )
        if self.type not in ("revolute", "prismatic", "fixed"):
            raise ValueError(
                f"type: expected 'revolute', 'prismatic' or 'fixed', got {self.type!r}"
            )
        if not np.linalg.norm(self.axis_O) > 0:
            raise ValueError(f"axis_O: expected a non-zero direction, got {self.axis_O}")
        if self.type != "fixed" and not self.lower < self.upper:
            raise ValueError(
                f"lower, upper: expected lower < upper, got {self.lower}, {self.upper}"
            )


_FRICTION = """<drake:proximity_properties>
          <drake:mu_dynamic>{mu_d}</drake:mu_dynamic>
          <drake:mu_static>{mu_s}</drake:mu_static>
          <drake:hunt_crossley_dissipation>1.0</drake:hunt_crossley_dissipation>
        </drake:proximity_properties>"""


def _friction(part: Box | Cylinder, mu_static: float, mu_dynamic: float) -> str:
    if part.friction is not None:
        mu_static, mu_dynamic = part.friction.mu_static, part.friction.mu_dynamic
    return _FRICTION.format(mu_s=mu_static, mu_d=mu_dynamic)


def _material(part: Box | Cylinder) -> str:
    rgba = " ".join(f"{c:.4g}" for c in part.rgba)
    texture = ""
    if part.texture is not None:
        texture = f"\n          <drake:diffuse_map>{texture_uri(part.texture)}</drake:diffuse_map>"
    return f"<material><diffuse>{rgba}</diffuse>{texture}\n        </material>"


def _geometry(part: Box | Cylinder, size=None) -> str:
    if isinstance(part, Box):
        s = size if size is not None else part.size
        return f"<box><size>{s[0]:.9g} {s[1]:.9g} {s[2]:.9g}</size></box>"
    return (
        f"<cylinder><radius>{part.radius:.9g}</radius><length>{part.length:.9g}</length></cylinder>"
    )


def _inertial(link: LinkSpec) -> str:
    volumes = np.array([p.volume() for p in link.parts])
    masses = link.mass * volumes / volumes.sum()
    com = sum(m * p.X_LG.translation() for m, p in zip(masses, link.parts, strict=True)) / link.mass
    inertia = np.zeros((3, 3))
    for m, p in zip(masses, link.parts, strict=True):
        R = p.X_LG.rotation().matrix()
        d = p.X_LG.translation() - com
        inertia += R @ p.inertia_about_centre(m) @ R.T + m * (d @ d * np.eye(3) - np.outer(d, d))
    i = inertia
    return (
        f"<inertial><pose>{com[0]:.9g} {com[1]:.9g} {com[2]:.9g} 0 0 0</pose>"
        f"<mass>{link.mass:.9g}</mass><inertia>"
        f"<ixx>{i[0, 0]:.9g}</ixx><ixy>{i[0, 1]:.9g}</ixy><ixz>{i[0, 2]:.9g}</ixz>"
        f"<iyy>{i[1, 1]:.9g}</iyy><iyz>{i[1, 2]:.9g}</iyz><izz>{i[2, 2]:.9g}</izz>"
        f"</inertia></inertial>"
    )


def _link_sdf(link: LinkSpec, mu_static: float, mu_dynamic: float) -> str:
    lines = [f'    <link name="{link.name}">', f"      <pose>{_pose_text(link.X_OL)}</pose>"]
    lines.append("      " + _inertial(link))
    for n, part in enumerate(link.parts):
        pieces = part.tiles() if isinstance(part, Box) else [(None, part.X_LG)]
        for t, (size, X_LT) in enumerate(pieces):
            lines.append(
                f'      <visual name="visual_{n}_{t}"><pose>{_pose_text(X_LT)}</pose>\n'
                f"        <geometry>{_geometry(part, size)}</geometry>\n"
                f"        {_material(part)}\n      </visual>"
            )
        if part.collision:
            lines.append(
                f'      <collision name="collision_{n}"><pose>{_pose_text(part.X_LG)}</pose>\n'
                f"        <geometry>{_geometry(part)}</geometry>\n"
                f"        {_friction(part, mu_static, mu_dynamic)}\n      </collision>"
            )
    lines.append("    </link>")
    return "\n".join(lines)


def _joint_sdf(joint: JointSpec, links: dict[str, LinkSpec]) -> str:
    X_OC = links[joint.child].X_OL
    X_CJ = X_OC.inverse() @ joint.X_OJ
    head = (
        f'    <joint name="{joint.name}" type="{joint.type}">\n'
        f"      <parent>{joint.parent}</parent><child>{joint.child}</child>\n"
        f"      <pose>{_pose_text(X_CJ)}</pose>"
    )
    if joint.type == "fixed":
        return head + "\n    </joint>"
    spring = ""
    if joint.spring_stiffness > 0:
        spring = (
            f"<spring_reference>{joint.spring_reference:.9g}</spring_reference>"
            f"<spring_stiffness>{joint.spring_stiffness:.9g}</spring_stiffness>"
        )
    axis_J = joint.X_OJ.rotation().inverse() @ (
        np.asarray(joint.axis_O, float) / np.linalg.norm(joint.axis_O)
    )
    return (
        head + "\n      <axis>"
        f"<xyz>{axis_J[0]:.9g} {axis_J[1]:.9g} {axis_J[2]:.9g}</xyz>"
        f"<limit><lower>{joint.lower:.9g}</lower><upper>{joint.upper:.9g}</upper>"
        f"<effort>0</effort></limit>"
        f"<dynamics><damping>{joint.damping:.9g}</damping>{spring}</dynamics></axis>\n"
        "    </joint>"
    )


def model_sdf(
    *,
    model_name: str,
    X_WO: RigidTransform,
    links: Sequence[LinkSpec],
    joints: Sequence[JointSpec] = (),
    mu_static: float = 0.5,
    mu_dynamic: float = 0.4,
) -> str:
    """Writes one SDFormat model.

    Args:
        model_name: the model (instance) name.
        X_WO: the model frame's pose in the world.
        links: the bodies, posed in the model frame.
        joints: the joints between the links.
        mu_static, mu_dynamic: Coulomb friction coefficients of every collision
            geometry (dimensionless).

    Returns:
        The SDFormat text.

    Raises:
        ValueError: for duplicate link names or joints naming unknown links.
    """
    by_name = {link.name: link for link in links}
    if len(by_name) != len(links):
        raise ValueError(f"links: duplicate link names in {[link.name for link in links]}")
    for joint in joints:
        for end in (joint.parent, joint.child):
            if end not in by_name:
                raise ValueError(
                    f"joints: joint {joint.name!r} names link {end!r}, expected one of "
                    f"{sorted(by_name)}"
                )
    body = [_link_sdf(link, mu_static, mu_dynamic) for link in links]
    for link in links:
        if link.welded_to_world:
            body.append(
                f'    <joint name="{link.name}_weld" type="fixed">'
                f"<parent>world</parent><child>{link.name}</child></joint>"
            )
    body += [_joint_sdf(joint, by_name) for joint in joints]
    return (
        '<?xml version="1.0"?>\n<sdf version="1.9" xmlns:drake="http://drake.mit.edu">\n'
        f'  <model name="{model_name}">\n    <pose>{_pose_text(X_WO)}</pose>\n'
        + "\n".join(body)
        + "\n  </model>\n</sdf>\n"
    )
