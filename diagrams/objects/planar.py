"""Planar tools lying flat on the table, and planar chains (thesis chapters 6, 11).

The thesis's real tools (scissors, shears, pliers, stapler, a 90 cm wooden toy)
are scaled to table-top objects that a camera about 1 m away sees with enough
texture on every link: each link is at least 6 cm wide and 18-32 cm long, as
listed in each factory's defaults. Every object lies with its long axis along
world x (across the image) around the workspace centre (0.6, 0, 0); every body
is free (the whole tool slides on the table), and links stack in thin layers so
that crossing links do not interpenetrate.
"""

from __future__ import annotations

import math
import re

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from diagrams.objects.catalog import CatalogObject, register
from diagrams.objects.sdf_builder import Box, JointSpec, LinkSpec, model_sdf, pose

__all__ = [
    "THESIS_CHAINS",
    "planar_chain",
    "pliers",
    "scissors",
    "shears",
    "stapler",
    "stapler_upright",
    "wooden_toy",
]

#: The chains of the thesis's learning experiments (chapter 11).
THESIS_CHAINS = ("PRPRPRP", "RPRPRPR", "RRRRRRRR", "RRPRPRRPR")

_CENTRE = (0.6, 0.0, 0.0)


def _positive(**values: float) -> None:
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name}: expected a positive number, got {value!r}")


def _default_pose(x: float, y: float, yaw: float) -> RigidTransform:
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), np.array([x, y, 0.0]))


def _crossing_tool(
    *,
    name: str,
    description: str,
    length: float,
    width: float,
    thickness: float,
    pivot_fraction: float,
    opening: float,
    mass: float,
    textures: tuple[str, str],
    x: float,
    y: float,
    yaw: float,
    params: dict,
) -> CatalogObject:
    """Two flat links crossing at a pivot with a vertical revolute axis."""
    _positive(length=length, width=width, thickness=thickness, mass=mass)
    if not 0.05 <= pivot_fraction <= 0.95:
        raise ValueError(f"pivot_fraction: expected a value in [0.05, 0.95], got {pivot_fraction}")
    if not 0 <= opening < math.pi / 2:
        raise ValueError(f"opening: expected radians in [0, pi/2), got {opening}")
    # Both links pivot at the model origin; link a turned by +opening/2, b by -opening/2.
    centre_offset = (0.5 - pivot_fraction) * length

    def build(model_name: str, X_WO: RigidTransform):
        links = []
        for k, (sign, texture) in enumerate(zip((1.0, -1.0), textures, strict=True)):
            yaw_k = sign * opening / 2
            X_OL = RigidTransform(RotationMatrix.MakeZRotation(yaw_k), [0, 0, k * thickness])
            part = Box(
                size=(length, width, thickness),
                X_LG=pose((centre_offset, 0, thickness / 2)),
                texture=texture,
            )
            links.append(
                LinkSpec(name=f"{name}_link_{'ab'[k]}", X_OL=X_OL, mass=mass, parts=(part,))
            )
        joint = JointSpec(
            name=f"{name}_pivot",
            type="revolute",
            parent=links[0].name,
            child=links[1].name,
            X_OJ=pose((0, 0, thickness)),
            axis_O=(0, 0, -1),
            lower=-opening,
            upper=math.pi - opening,
            damping=0.02,
        )
        return [
            (model_name, model_sdf(model_name=model_name, X_WO=X_WO, links=links, joints=[joint]))
        ]

    return CatalogObject(
        name=name,
        default_pose=_default_pose(x, y, yaw),
        params=params,
        description=description,
        builder=build,
    )


@register("scissors")
def scissors(
    *,
    length: float = 0.38,
    width: float = 0.11,
    thickness: float = 0.008,
    pivot_fraction: float = 0.45,
    opening: float = math.radians(45),
    mass: float = 0.1,
    x: float = 0.6,
    y: float = 0.0,
    yaw: float = 0.0,
) -> CatalogObject:
    """Scissors: two 38 x 11 cm blades crossing near their middle, opened 45 degrees.

    Args:
        length, width, thickness: one blade's size, metres.
        pivot_fraction: where the pivot sits along a blade, from its handle end.
        opening: the initial angle between the blades, radians (q = 0 there;
            q > 0 opens them further).
        mass: one blade's mass, kg.
        x, y, yaw: the default pose on the table (m, m, rad).
    """
    return _crossing_tool(
        name="scissors",
        description="scissors scaled to 38 cm blades; one vertical revolute joint",
        length=length,
        width=width,
        thickness=thickness,
        pivot_fraction=pivot_fraction,
        opening=opening,
        mass=mass,
        textures=("red", "blue"),
        x=x,
        y=y,
        yaw=yaw,
        params=dict(locals()),
    )


@register("shears")
def shears(
    *,
    length: float = 0.38,
    width: float = 0.10,
    thickness: float = 0.01,
    pivot_fraction: float = 0.6,
    opening: float = math.radians(40),
    mass: float = 0.15,
    x: float = 0.6,
    y: float = 0.0,
    yaw: float = 0.0,
) -> CatalogObject:
    """Garden shears: 38 x 10 cm arms, the pivot 60 % along, opened 40 degrees.

    Args:
        length, width, thickness: one arm's size, metres.
        pivot_fraction: the pivot position along an arm, from its handle end.
        opening: the initial angle between the arms, radians.
        mass: one arm's mass, kg.
        x, y, yaw: the default pose on the table (m, m, rad).
    """
    return _crossing_tool(
        name="shears",
        description="garden shears scaled to 38 cm arms; one vertical revolute joint",
        length=length,
        width=width,
        thickness=thickness,
        pivot_fraction=pivot_fraction,
        opening=opening,
        mass=mass,
        textures=("green", "orange"),
        x=x,
        y=y,
        yaw=yaw,
        params=dict(locals()),
    )


@register("pliers")
def pliers(
    *,
    length: float = 0.34,
    width: float = 0.11,
    thickness: float = 0.012,
    pivot_fraction: float = 0.72,
    opening: float = math.radians(40),
    mass: float = 0.15,
    x: float = 0.6,
    y: float = 0.0,
    yaw: float = 0.0,
) -> CatalogObject:
    """Pliers: 34 x 11 cm arms, the pivot 72 % along from the handle end, opened 40 degrees.

    Args:
        length, width, thickness: one arm's size, metres.
        pivot_fraction: the pivot position along an arm, from its handle end.
        opening: the initial angle between the arms, radians.
        mass: one arm's mass, kg.
        x, y, yaw: the default pose on the table (m, m, rad).
    """
    return _crossing_tool(
        name="pliers",
        description="pliers scaled to 34 cm arms; one vertical revolute joint",
        length=length,
        width=width,
        thickness=thickness,
        pivot_fraction=pivot_fraction,
        opening=opening,
        mass=mass,
        textures=("purple", "yellow"),
        x=x,
        y=y,
        yaw=yaw,
        params=dict(locals()),
    )


@register("stapler")
def stapler(
    *,
    length: float = 0.30,
    width: float = 0.065,
    height: float = 0.04,
    gap: float = 0.002,
    opening: float = math.radians(15),
    base_mass: float = 0.3,
    arm_mass: float = 0.15,
    x: float = 0.6,
    y: float = 0.0,
    yaw: float = 0.0,
) -> CatalogObject:
    """Stapler lying on its side, as the thesis's planar tools (its Figure 6.10).

    The base and the top arm lie side by side on the table, hinged at their back
    end (model x = -length/2) about a vertical axis on the seam between them; the
    arm (on the model's +y side) swings open in the table's plane, away from the
    base. Both bodies are free on the table. q = 0 at ``opening``; q = -opening
    closes the arm against the base, q = pi - opening folds it right back.
    :func:`stapler_upright` is the same tool standing on its base, its hinge
    horizontal.

    Args:
        length: the base's length, metres (the arm is 95 % of it).
        width: each body's width on the table, metres (a stapler's height, scaled
            so that each body's top face carries enough texture).
        height: each body's height above the table, metres.
        gap: the gap between the closed arm and the base, metres.
        opening: the initial angle between the arm and the base, radians (q = 0).
        base_mass, arm_mass: kg.
        x, y, yaw: the default pose on the table (m, m, rad).
    """
    _positive(length=length, width=width, height=height, gap=gap)
    _positive(base_mass=base_mass, arm_mass=arm_mass)
    if not 0 <= opening < math.pi / 2:
        raise ValueError(f"opening: expected radians in [0, pi/2), got {opening}")
    params = dict(locals())
    hinge = np.array([-length / 2, 0.0, 0.0])

    def build(model_name: str, X_WO: RigidTransform):
        base = LinkSpec(
            name="stapler_base",
            mass=base_mass,
            parts=(
                Box(
                    size=(length, width, height),
                    X_LG=pose((0, -(gap / 2 + width / 2), height / 2)),
                    texture="gray",
                ),
            ),
        )
        # The arm frame sits at the hinge, turned open by `opening` about +z.
        arm = LinkSpec(
            name="stapler_arm",
            X_OL=RigidTransform(RotationMatrix.MakeZRotation(opening), hinge),
            mass=arm_mass,
            parts=(
                Box(
                    size=(0.95 * length, width, height),
                    X_LG=pose((0.475 * length, gap / 2 + width / 2, height / 2)),
                    texture="pink",
                ),
            ),
        )
        joint = JointSpec(
            name="stapler_hinge",
            type="revolute",
            parent=base.name,
            child=arm.name,
            X_OJ=RigidTransform(hinge + [0.0, 0.0, height]),
            axis_O=(0, 0, 1),
            lower=-opening,
            upper=math.pi - opening,
            damping=0.02,
        )
        text = model_sdf(model_name=model_name, X_WO=X_WO, links=[base, arm], joints=[joint])
        return [(model_name, text)]

    return CatalogObject(
        name="stapler",
        default_pose=_default_pose(x, y, yaw),
        params=params,
        description="stapler on its side, scaled to 30 x 6.5 cm; one vertical revolute hinge",
        builder=build,
    )


@register("stapler_upright")
def stapler_upright(
    *,
    length: float = 0.30,
    width: float = 0.08,
    base_height: float = 0.025,
    arm_height: float = 0.03,
    opening: float = math.radians(15),
    base_mass: float = 0.3,
    arm_mass: float = 0.15,
    spring_stiffness: float = 0.3,
    hinge_friction: float | None = None,
    x: float = 0.6,
    y: float = 0.0,
    yaw: float = 0.0,
) -> CatalogObject:
    """Stapler standing on its base, the top arm hinged at the back; the arm opens upward.

    The hinge axis is horizontal, across the stapler (model -y), at the back end
    (model x = -length/2) on top of the base; q > 0 lifts the arm.

    Args:
        length, width: the footprint, metres.
        base_height, arm_height: the two parts' heights, metres.
        opening: the arm's initial angle above the base, radians (q = 0 there).
        base_mass, arm_mass: kg.
        spring_stiffness: the hinge's torsion spring, N m/rad; its rest angle is
            chosen so that it holds the arm against gravity at q = 0. 0.3 N m/rad (a
            weak spring, as a desk stapler's): with 1 N m/rad the fingertip's pushes
            (at most 15 N) turned the arm by under 5 degrees.
        hinge_friction: the hinge's dry friction limit, N m (the station adds
            :class:`systems.joint_friction.JointStiction`); None: 1.5 times the largest
            net torque of the spring and gravity over the hinge's range, so that the arm
            stays where a push leaves it (as an opened stapler does), instead of
            springing back to ``opening``. 0.28 N m by default.
        x, y, yaw: the default pose on the table (m, m, rad).
    """
    _positive(length=length, width=width, base_height=base_height, arm_height=arm_height)
    _positive(base_mass=base_mass, arm_mass=arm_mass, spring_stiffness=spring_stiffness)
    if not 0 <= opening < math.pi / 3:
        raise ValueError(f"opening: expected radians in [0, pi/3), got {opening}")
    # The arm's centre of mass in its frame, and gravity's torque about the hinge at
    # q = 0 (N m), which the spring balances.
    com = np.array([0.475 * length, arm_height / 2 + 0.002])
    lever = float(np.linalg.norm(com))
    tilt = math.atan2(com[1], com[0])
    gravity_torque = arm_mass * 9.81 * lever * math.cos(opening + tilt)
    upper = math.radians(100) - opening
    if hinge_friction is None:
        q = np.linspace(-opening, upper, 201)
        net = (
            -spring_stiffness * q
            + gravity_torque
            - arm_mass * 9.81 * lever * np.cos(opening + tilt + q)
        )
        hinge_friction = 1.5 * float(np.max(np.abs(net)))
    _positive(hinge_friction=hinge_friction)
    params = dict(locals())
    for name in ("q", "net", "com", "lever", "tilt", "gravity_torque", "upper"):
        params.pop(name, None)

    def build(model_name: str, X_WO: RigidTransform):
        base = LinkSpec(
            name="stapler_base",
            mass=base_mass,
            parts=(
                Box(
                    size=(length, width, base_height),
                    X_LG=pose((0, 0, base_height / 2)),
                    texture="gray",
                ),
            ),
        )
        hinge = np.array([-length / 2, 0.0, base_height])
        # The arm frame sits at the hinge, turned up by `opening` about -y.
        X_OA = RigidTransform(RotationMatrix.MakeYRotation(-opening), hinge)
        arm = LinkSpec(
            name="stapler_arm",
            X_OL=X_OA,
            mass=arm_mass,
            parts=(
                Box(
                    size=(0.95 * length, 0.9 * width, arm_height),
                    X_LG=pose((0.475 * length, 0, arm_height / 2 + 0.002)),
                    texture="pink",
                ),
            ),
        )
        joint = JointSpec(
            name="stapler_hinge",
            type="revolute",
            parent=base.name,
            child=arm.name,
            X_OJ=RigidTransform(hinge),
            axis_O=(0, -1, 0),
            lower=-opening,
            upper=upper,
            damping=0.02,
            spring_stiffness=spring_stiffness,
            spring_reference=gravity_torque / spring_stiffness,
        )
        text = model_sdf(model_name=model_name, X_WO=X_WO, links=[base, arm], joints=[joint])
        return [(model_name, text)]

    return CatalogObject(
        name="stapler_upright",
        default_pose=_default_pose(x, y, yaw),
        params=params,
        description="stapler scaled to 30 x 8 cm; one horizontal revolute hinge (opens upward)",
        builder=build,
        joint_friction={"stapler_hinge": hinge_friction},
    )


#: How far a revolute pivot sits from the ends of both links, as a share of a link width.
_R_INSET = 0.15

#: The overlap of a prismatic child on its parent at q = 0, as a share of a link length.
_P_OVERLAP = 0.1
#: The foot under the free end of a chain's first link on the upper layer, in link lengths:
#: clear of the neighbour's overlap at the other end (at most _P_OVERLAP plus a prismatic
#: joint's 20 % travel, or the revolute inset).
_END_FOOT = 0.25


#: Where chains may lie (world, metres): x and y bounds in the camera's view,
#: and the largest distance from the arm's base for a downward push.
CHAIN_AREA = {"x": (0.3, 0.9), "y": (-0.36, 0.3), "reach": 0.8}


def _outside_chain_area(p_W: np.ndarray) -> float:
    """How far (metres, summed over the limits) a point lies outside CHAIN_AREA."""
    (x0, x1), (y0, y1) = CHAIN_AREA["x"], CHAIN_AREA["y"]
    x, y = float(p_W[0]), float(p_W[1])
    return (
        max(x0 - x, 0.0)
        + max(x - x1, 0.0)
        + max(y0 - y, 0.0)
        + max(y - y1, 0.0)
        + max(math.hypot(x, y) - CHAIN_AREA["reach"], 0.0)
    )


def _rectangles_overlap(a: tuple[np.ndarray, float], b: tuple[np.ndarray, float], L, w) -> bool:
    """Whether two L x w rectangles (centre (2,), heading rad) overlap (separating axes)."""
    corners = []
    axes = []
    for c, h in (a, b):
        u = np.array([math.cos(h), math.sin(h)])
        v = np.array([-u[1], u[0]])
        corners.append(
            np.array([c + su * u * L / 2 + sv * v * w / 2 for su in (-1, 1) for sv in (-1, 1)])
        )
        axes += [u, v]
    for axis in axes:
        pa, pb = corners[0] @ axis, corners[1] @ axis
        if pa.max() <= pb.min() + 1e-9 or pb.max() <= pa.min() + 1e-9:
            return False
    return True


def _chain_layout(
    spec: str,
    *,
    link_length: float,
    link_width: float,
    max_turn: float,
    start_W: tuple[float, float],
) -> list[tuple[np.ndarray, float]]:
    """Lays out a chain's links on the table, greedily.

    Each revolute joint picks the turn (multiples of max_turn/6 up to
    +-max_turn) whose next links (the run of prismatic links after it
    included) overlap no earlier link other than their neighbour, stay inside a
    table area that is in the camera's view and within the arm's reach
    (:data:`CHAIN_AREA`; the model origin, the first link's back end, is at
    ``start_W`` in the world), and lie farthest from the links already placed
    (in that order of priority: the area is a soft limit that long straight
    prismatic runs can exceed); prismatic joints go straight.

    Returns:
        (back-end point (2,), heading rad) of each link, in the model frame.
    """
    L, w = link_length, link_width

    def direction(h):
        return np.array([math.cos(h), math.sin(h)])

    def centre(p, h):
        return p + direction(h) * L / 2

    def outside(c):
        return _outside_chain_area(c + np.asarray(start_W, dtype=float))

    placed = [(np.zeros(2), 0.0)]
    candidates = [k * max_turn / 6 * sgn for k in range(1, 7) for sgn in (1, -1)]
    for i, kind in enumerate(spec):
        p, h = placed[-1]
        if kind == "P":
            placed.append((p + direction(h) * (1 - _P_OVERLAP) * L, h))
            continue
        run = len(spec[i + 1 :]) - len(spec[i + 1 :].lstrip("P")) + 1
        pivot = p + direction(h) * (L - _R_INSET * w)
        earlier = [(centre(pp, hh), hh) for pp, hh in placed[:-1]]
        best = None
        for turn in candidates:
            h2 = h + turn
            q = pivot - direction(h2) * _R_INSET * w
            new = [
                (centre(q + direction(h2) * k * (1 - _P_OVERLAP) * L, h2), h2) for k in range(run)
            ]
            gap = min((np.linalg.norm(c - d) for c, _ in new for d, _ in earlier), default=1.2 * L)
            hits = sum(_rectangles_overlap(n, e, L, w) for n in new for e in earlier)
            score = min(gap, 1.2 * L) - 10.0 * sum(outside(c) for c, _ in new) - 100.0 * hits
            score -= 0.01 * abs(turn)
            if best is None or score > best[0]:
                best = (score, q, h2)
        placed.append((best[1], best[2]))
    return placed


def _chain_top_parity(spec: str) -> int:
    """The parity (0 even, 1 odd) of the link indices on the upper layer of a chain.

    A prismatic joint's child overlaps its parent along the parent's axis, and a
    revolute neighbour overlaps its other end: a child on the lower layer (on the
    table) has both end faces under upper-layer links, where no fingertip reaches
    (measured on chain_RPRPRPR: the pushes along link_4 and link_6 landed on the
    neighbour over the end and pushed that; pressed onto the link's own top, the
    fingertip cannot drag it, since the press adds as much to the link's table
    friction as to the drag). On the upper layer the child's end faces stand above
    its parent's top, where the fingertip touches them. So the parity that puts the
    most prismatic children on top; odd (the first link on the table) on a tie.
    """
    children = [i + 1 for i, kind in enumerate(spec) if kind == "P"]
    odd = sum(c % 2 == 1 for c in children)
    return 1 if odd >= len(children) - odd else 0


def _chain_links_and_joints(
    spec: str,
    *,
    link_length: float,
    link_width: float,
    thickness: float,
    max_turn: float,
    mass: float,
    first_fixed: bool,
    textures: tuple[str, ...],
    prefix: str,
    start_W: tuple[float, float] = (0.32, -0.28),
    first_mass: float | None = None,
) -> tuple[list[LinkSpec], list[JointSpec]]:
    """The links and joints of a chain laid out by :func:`_chain_layout`.

    Consecutive links alternate between two layers (heights 0 and
    ``thickness``) so that overlapping neighbours do not interpenetrate; which
    links go on top is :func:`_chain_top_parity`'s choice. A first link on the upper
    layer stands on a foot under its free end (:data:`_END_FOOT`).
    """
    L, w = link_length, link_width
    layout = _chain_layout(spec, link_length=L, link_width=w, max_turn=max_turn, start_W=start_W)
    top = _chain_top_parity(spec)
    links: list[LinkSpec] = []
    joints: list[JointSpec] = []
    for i, (p, h) in enumerate(layout):
        z = thickness if i % 2 == top else 0.0
        texture = textures[i % len(textures)]
        parts = [Box(size=(L, w, thickness), X_LG=pose((L / 2, 0, thickness / 2)), texture=texture)]
        if z > 0 and i == 0:
            # The first link on the upper layer has one neighbour: held level by that
            # joint alone it would hang above the table and slide without friction
            # (chain_RPRPRPR: pushing link_1 then turned the chain, not joint_0). It
            # stands on a foot under its free end, as a real one would rest on the table
            # there. Not the last link: on chain_PRPRPRP's link_7 a foot cost link_6 its
            # only successful push (pull_minor -10.9 -> -1.3 deg), so it still hangs.
            foot = _END_FOOT * L
            parts.append(
                Box(
                    size=(foot, w, thickness),
                    X_LG=pose((foot / 2, 0, -thickness / 2)),
                    texture=texture,
                )
            )
        links.append(
            LinkSpec(
                name=f"{prefix}link_{i}",
                X_OL=RigidTransform(RotationMatrix.MakeZRotation(h), [p[0], p[1], z]),
                mass=first_mass if i == 0 and first_mass is not None else mass,
                parts=tuple(parts),
                welded_to_world=first_fixed and i == 0,
            )
        )
    for i, kind in enumerate(spec):
        p, h = layout[i]
        child_p, child_h = layout[i + 1]
        z = thickness if (i + 1) % 2 == top else 0.0  # the child's layer
        d = np.array([math.cos(h), math.sin(h)])
        if kind == "R":
            pivot = p + d * (L - _R_INSET * w)
            joints.append(
                JointSpec(
                    name=f"{prefix}joint_{i}",
                    type="revolute",
                    parent=links[i].name,
                    child=links[i + 1].name,
                    X_OJ=RigidTransform([pivot[0], pivot[1], z]),
                    axis_O=(0, 0, 1),
                    lower=-math.radians(100),
                    upper=math.radians(100),
                    damping=0.02,
                )
            )
        else:
            joints.append(
                JointSpec(
                    name=f"{prefix}joint_{i}",
                    type="prismatic",
                    parent=links[i].name,
                    child=links[i + 1].name,
                    X_OJ=RigidTransform(
                        RotationMatrix.MakeZRotation(child_h), [child_p[0], child_p[1], z]
                    ),
                    axis_O=(d[0], d[1], 0.0),
                    lower=-0.2 * L,
                    upper=0.1 * L,
                    damping=0.5,
                )
            )
    return links, joints


_CHAIN_TEXTURES = ("red", "blue", "green", "orange", "purple", "cyan", "yellow", "pink", "wood")


@register("planar_chain")
def planar_chain(
    *,
    spec: str = "PRPRPRP",
    link_length: float = 0.22,
    link_width: float = 0.1,
    thickness: float = 0.01,
    max_turn: float = math.radians(90),
    mass: float = 0.05,
    first_fixed: bool = False,
    first_mass: float | None = None,
    x: float = 0.32,
    y: float = -0.28,
    yaw: float = 0.0,
) -> CatalogObject:
    """A planar chain of flat links from a joint string such as "PRPRPRP".

    ``spec`` lists the joints from the first link on: "R" a revolute joint with
    a vertical axis (limits +-100 degrees), "P" a prismatic joint along the
    parent link (the child overlaps the parent by 15 % of a length and slides
    from -20 % to +10 % of a length). The chain is laid out greedily inside a
    0.80 x 0.52 m area so that long chains stay in view and in reach (see
    ``_chain_layout``).

    Args:
        spec: the joint string, letters R and P, 1 to 12 joints.
        link_length, link_width, thickness: each link's size, metres.
        max_turn: the largest bend the layout uses at a revolute joint, radians.
        mass: each link's mass, kg.
        first_fixed: weld the first link to the world instead of leaving it free. The
            welded chain jams on the table: with the exact joints it is a rigid
            cantilever that cannot lift, and SAP's convex friction (its "gliding", which
            lifts a sliding body) turns into normal force instead (measured, "RR": a 10 N
            push on link_1 pressed link_2, 0.05 kg, on the table with 25 N, and joint_0
            turned 4 of 30 degrees). ``first_mass`` holds the end down by friction instead.
        first_mass: the first link's mass, kg (None: ``mass``). A heavy first link
            holds the chain's end on the table by its friction, as a clamp would ("RR"
            with 2 kg: the same push turned joint_0 32 degrees at 3.4 N).
        x, y: the model origin (the first link's back end) in the world,
            metres; the layout keeps the chain in view and in reach from there.
        yaw: the model's rotation about z, radians.

    Raises:
        ValueError: for a bad spec or size.
    """
    if not isinstance(spec, str) or not re.fullmatch(r"[RP]{1,12}", spec):
        raise ValueError(f"spec: expected 1 to 12 letters R or P, got {spec!r}")
    _positive(link_length=link_length, link_width=link_width, thickness=thickness, mass=mass)
    _positive(max_turn=max_turn)
    if first_mass is not None:
        _positive(first_mass=first_mass)
    params = dict(locals())
    arguments = dict(
        link_length=link_length,
        link_width=link_width,
        thickness=thickness,
        max_turn=max_turn,
        mass=mass,
        first_fixed=first_fixed,
        first_mass=first_mass,
        textures=_CHAIN_TEXTURES,
        prefix="",
        start_W=(x, y),
    )
    x0, y0 = x, y

    def build(model_name: str, X_WO: RigidTransform):
        links, joints = _chain_links_and_joints(spec, **arguments)
        return [
            (model_name, model_sdf(model_name=model_name, X_WO=X_WO, links=links, joints=joints))
        ]

    return CatalogObject(
        name=f"chain_{spec}",
        default_pose=_default_pose(x0, y0, yaw),
        params=params,
        description=f"planar chain {spec}: {len(spec) + 1} links of "
        f"{link_length * 100:.0f} x {link_width * 100:.0f} cm",
        builder=build,
    )


def _register_thesis_chain(spec: str) -> None:
    def factory(*, first_fixed: bool = False, link_length: float = 0.22) -> CatalogObject:
        return planar_chain(spec=spec, first_fixed=first_fixed, link_length=link_length)

    factory.__doc__ = f"The thesis's planar chain {spec} (see planar_chain)."
    register(f"chain_{spec}")(factory)


for _spec in THESIS_CHAINS:
    _register_thesis_chain(_spec)


@register("wooden_toy")
def wooden_toy(
    *,
    bar_length: float = 0.26,
    bar_width: float = 0.12,
    thickness: float = 0.015,
    mass: float = 0.08,
    x: float = 0.3,
    y: float = -0.3,
    yaw: float = 0.0,
) -> CatalogObject:
    """The thesis's wooden toy (90 cm, fig. 6.1) scaled to 26 x 12 cm bars.

    Four flat bars: bar 0 -R- bar 1 -P- bar 2 -R- bar 3 (one prismatic and two
    revolute joints, all in the table plane), in wood-like colour palettes.

    Args:
        bar_length, bar_width, thickness: each bar's size, metres.
        mass: each bar's mass, kg.
        x, y: the first bar's back end in the world, metres.
        yaw: the model's rotation about z, radians.
    """
    _positive(bar_length=bar_length, bar_width=bar_width, thickness=thickness, mass=mass)
    params = dict(locals())
    arguments = dict(
        link_length=bar_length,
        link_width=bar_width,
        thickness=thickness,
        max_turn=math.radians(60),
        mass=mass,
        first_fixed=False,
        textures=("wood", "orange", "yellow", "red"),
        prefix="toy_",
        start_W=(x, y),
    )

    def build(model_name: str, X_WO: RigidTransform):
        links, joints = _chain_links_and_joints("RPR", **arguments)
        return [
            (model_name, model_sdf(model_name=model_name, X_WO=X_WO, links=links, joints=joints))
        ]

    return CatalogObject(
        name="wooden_toy",
        default_pose=_default_pose(x, y, yaw),
        params=params,
        description="wooden toy of four 26 x 12 cm bars: revolute, prismatic, revolute",
        builder=build,
    )
