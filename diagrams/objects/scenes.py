"""The thesis's ten 3-D scenes (chapter 10), scaled to table-top size.

Every scene faces the default camera (fronts toward world -y) around the
workspace centre (0.6, 0, 0) and stays below the camera's upper view limit
(about 0.4 m high at y = 0.1). Static parts (door frames, cabinets) are welded
to the world; free objects (the box, laptop, shelf, train, tricycle, the set of
drawers) slide on the table. Joint position 0 is the closed state; a scene's
initial opening is set as the joint's default position. Objects that must be
pulled (refrigerator door, drawers) carry a bar handle on standoffs that the
fingertip can hook from behind. Static distractors follow the thesis: a
picture cube beside the box and the cupboard, a power supply beside the laptop,
game tokens beside the train, two jars beside the refrigerator.

Sizes (metres, defaults of each factory):

* box with flap: 0.22 x 0.16 x 0.12 box, 0.22 x 0.16 lid hinged at the back;
* office door: 0.22 x 0.30 door in a 0.30 x 0.34 frame, vertical hinge;
* refrigerator: 0.22 x 0.18 x 0.28 cabinet, full-height door, vertical hinge;
* laptop: 0.26 x 0.18 keyboard, screen hinged at the back, opened 115 degrees;
* cupboard: 0.34 x 0.16 x 0.26 cabinet, a static left and a sliding right door;
* shelf on wheels: 0.30 x 0.18 shelf, two boards (bottom and top) welded together;
* toy train: 0.18 engine and 0.17 car (9 cm wide, 8 cm high) coupled by a vertical revolute joint;
* tricycle: a frame on two skids and a 0.18 m front wheel on a horizontal axle;
* elevator: a 0.36 x 0.34 wall with two 0.12 m doors sliding apart;
* set of drawers: a 0.30 x 0.20 x 0.24 cabinet with two drawers.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from diagrams.objects.catalog import CatalogObject, ModelText, register
from diagrams.objects.sdf_builder import (
    Box,
    Cylinder,
    Friction,
    JointSpec,
    LinkSpec,
    model_sdf,
    pose,
)

__all__ = [
    "box_with_flap",
    "cupboard",
    "drawers",
    "elevator",
    "laptop",
    "office_door",
    "refrigerator",
    "shelf_on_wheels",
    "toy_train",
    "tricycle",
]


#: How far a bar handle stands in front of its face, metres: the 30 mm
#: fingertip sphere fits behind it with 15 mm to spare.
HANDLE_STANDOFF = 0.045

#: The hinge stops of the box flap and the laptop screen, radians.
_FLAP_STOP = math.radians(110)
_SCREEN_STOP = math.radians(115)


def _at(x: float, y: float, yaw: float = 0.0) -> RigidTransform:
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), np.array([x, y, 0.0]))


def _check_sizes(**values: float) -> None:
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name}: expected a positive size or mass, got {value!r}")


def _block(size, centre, texture, *, collision=True, rgba=(1, 1, 1, 1)) -> Box:
    return Box(size=tuple(size), X_LG=pose(centre), texture=texture, collision=collision, rgba=rgba)


def _bar_handle(
    centre, length, *, vertical: bool, standoff: float = HANDLE_STANDOFF, bar: float = 0.012
) -> tuple[Box, ...]:
    """A bar handle in front (-y) of a face whose front plane passes through ``centre``.

    The bar runs vertically or along x, ``standoff`` in front of the face, on
    two standoffs, leaving a gap the 15 mm fingertip sphere can hook into
    (its centre at :func:`_hook_point`).
    """
    cx, cy, cz = centre
    y_bar = cy - standoff - bar / 2
    bar_size = (bar, bar, length) if vertical else (length, bar, bar)
    parts = [Box(size=bar_size, X_LG=pose((cx, y_bar, cz)), rgba=(0.15, 0.15, 0.15, 1), tile_m=0)]
    for s in (-1, 1):
        offset = s * (length / 2 - bar / 2)
        at = (
            (cx, cy - standoff / 2, cz + offset)
            if vertical
            else (cx + offset, cy - standoff / 2, cz)
        )
        parts.append(
            Box(size=(bar, standoff, bar), X_LG=pose(at), rgba=(0.15, 0.15, 0.15, 1), tile_m=0)
        )
    return tuple(parts)


def _hook_point(centre, standoff: float = HANDLE_STANDOFF) -> tuple[float, float, float]:
    """The middle of the gap behind a :func:`_bar_handle` with the same ``centre``."""
    cx, cy, cz = centre
    return (float(cx), float(cy - standoff / 2), float(cz))


def _static_model(name: str, X_WO: RigidTransform, links: list[LinkSpec]) -> ModelText:
    welded = [
        LinkSpec(
            name=link.name, X_OL=link.X_OL, mass=link.mass, parts=link.parts, welded_to_world=True
        )
        for link in links
    ]
    return (name, model_sdf(model_name=name, X_WO=X_WO, links=welded))


def _picture_cube(prefix: str, X_WO: RigidTransform, p_OC, side: float = 0.08) -> ModelText:
    cube = LinkSpec(
        name=f"{prefix}_picture_cube",
        X_OL=RigidTransform(np.asarray(p_OC, dtype=float)),
        mass=0.1,
        parts=(_block((side, side, side), (0, 0, side / 2), "yellow"),),
    )
    return _static_model(f"{prefix}_picture_cube", X_WO, [cube])


@register("box_with_flap")
def box_with_flap(
    *,
    length: float = 0.22,
    depth: float = 0.16,
    height: float = 0.12,
    flap_thickness: float = 0.01,
    flap_open: float = math.radians(110),
    box_mass: float = 0.4,
    flap_mass: float = 0.05,
    picture_cube: bool = True,
    x: float = 0.55,
    y: float = 0.05,
) -> CatalogObject:
    """A cardboard box (free on the table) whose lid flap is hinged at the back edge.

    The hinge runs along x on the back top edge; q = 0 is closed, q > 0 lifts
    the flap's front edge up to a stop at 110 degrees, where the default
    ``flap_open`` leaves it resting (Drake's joints have no dry friction, so an
    opening below 90 degrees falls closed). A static picture cube
    stands to the right (thesis experiment I).

    Args:
        length, depth, height: the box size (x, y, z), metres.
        flap_thickness: metres.
        flap_open: the flap's default opening, radians, in [0, 110 degrees].
        box_mass, flap_mass: kg.
        picture_cube: add the static picture cube.
        x, y: the box centre on the table, metres.
    """
    _check_sizes(length=length, depth=depth, height=height, flap_thickness=flap_thickness)
    _check_sizes(box_mass=box_mass, flap_mass=flap_mass)
    if not 0 <= flap_open <= _FLAP_STOP:
        raise ValueError(f"flap_open: expected radians in [0, {_FLAP_STOP:.3f}], got {flap_open}")
    params = dict(locals())

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        body = LinkSpec(
            name="box_body",
            mass=box_mass,
            parts=(_block((length, depth, height), (0, 0, height / 2), "orange"),),
        )
        hinge = np.array([0.0, depth / 2, height])
        flap = LinkSpec(
            name="box_flap",
            X_OL=RigidTransform(hinge),
            mass=flap_mass,
            parts=(
                _block(
                    (length, depth, flap_thickness),
                    (0, -depth / 2, flap_thickness / 2 + 0.001),
                    "blue",
                ),
            ),
        )
        joint = JointSpec(
            name="box_flap_hinge",
            type="revolute",
            parent="box_body",
            child="box_flap",
            X_OJ=RigidTransform(hinge),
            axis_O=(-1, 0, 0),
            lower=0.0,
            upper=_FLAP_STOP,
            damping=0.01,
        )
        models = [
            (
                model_name,
                model_sdf(model_name=model_name, X_WO=X_WO, links=[body, flap], joints=[joint]),
            )
        ]
        if picture_cube:
            models.append(_picture_cube(model_name, X_WO, (length / 2 + 0.12, 0.02, 0)))
        return models

    return CatalogObject(
        name="box_with_flap",
        default_pose=_at(x, y),
        params=params,
        description="box with a hinged lid flap and a static picture cube (thesis exp. I)",
        builder=build,
        default_positions={"box_flap_hinge": flap_open},
    )


def _frame_links(width, height, post, depth, texture) -> tuple[Box, ...]:
    """Two posts and a lintel in the x-z plane, centred on x = 0, front at y = -depth/2."""
    return (
        _block((post, depth, height), (-width / 2 + post / 2, 0, height / 2), texture),
        _block((post, depth, height), (width / 2 - post / 2, 0, height / 2), texture),
        _block((width - 2 * post, depth, post), (0, 0, height - post / 2), texture),
    )


@register("office_door")
def office_door(
    *,
    door_width: float = 0.22,
    door_height: float = 0.30,
    door_thickness: float = 0.015,
    post: float = 0.04,
    door_mass: float = 0.3,
    x: float = 0.6,
    y: float = 0.1,
) -> CatalogObject:
    """An office door in a frame welded to the table; the hinge is vertical.

    The hinge is on the left post (x - door_width/2); q > 0 swings the door
    away from the camera (+y), as the arm pushes it open (thesis experiment II).

    Args:
        door_width, door_height, door_thickness: the door panel, metres.
        post: the frame's post and lintel section, metres.
        door_mass: kg.
        x, y: the frame centre on the table, metres.
    """
    _check_sizes(door_width=door_width, door_height=door_height, door_thickness=door_thickness)
    _check_sizes(post=post, door_mass=door_mass)
    params = dict(locals())
    gap = 0.004
    width = door_width + 2 * post + 2 * gap
    height = door_height + post + gap + 0.005

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        frame = LinkSpec(
            name="door_frame",
            mass=2.0,
            parts=_frame_links(width, height, post, 0.04, "gray"),
            welded_to_world=True,
        )
        hinge = np.array([-door_width / 2, 0.0, 0.005])
        door = LinkSpec(
            name="door_panel",
            X_OL=RigidTransform(hinge),
            mass=door_mass,
            parts=(
                _block(
                    (door_width, door_thickness, door_height),
                    (door_width / 2, 0, door_height / 2),
                    "wood",
                ),
            ),
        )
        joint = JointSpec(
            name="door_hinge",
            type="revolute",
            parent="door_frame",
            child="door_panel",
            X_OJ=RigidTransform(hinge),
            axis_O=(0, 0, 1),
            lower=0.0,
            upper=math.radians(100),
            damping=0.05,
        )
        text = model_sdf(model_name=model_name, X_WO=X_WO, links=[frame, door], joints=[joint])
        return [(model_name, text)]

    return CatalogObject(
        name="office_door",
        default_pose=_at(x, y),
        params=params,
        description="door in a welded frame, vertical hinge, opens away from the camera",
        builder=build,
    )


@register("refrigerator")
def refrigerator(
    *,
    width: float = 0.22,
    depth: float = 0.18,
    height: float = 0.28,
    door_thickness: float = 0.02,
    door_mass: float = 0.3,
    distractors: bool = True,
    x: float = 0.6,
    y: float = 0.2,
) -> CatalogObject:
    """A refrigerator welded to the table; its door hinges on the right edge.

    q > 0 swings the door toward the camera (-y), as the arm pulls it by the
    bar handle near the left edge (thesis experiment III). The bar is horizontal, so
    that the fingertip can get behind it from above; the cabinet stands at y = 0.2 m,
    where -y (the opening) is also toward the arm, so a *pull* opens it. Two static
    jars stand on either side.

    Args:
        width, depth, height: the cabinet, metres.
        door_thickness: metres.
        door_mass: kg.
        distractors: add the two static jars.
        x, y: the cabinet centre on the table, metres.
    """
    _check_sizes(width=width, depth=depth, height=height, door_thickness=door_thickness)
    _check_sizes(door_mass=door_mass)
    params = dict(locals())
    fridge_handle = (-width + 0.06, -door_thickness / 2, height * 0.55)

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        cabinet = LinkSpec(
            name="fridge_cabinet",
            mass=5.0,
            parts=(_block((width, depth, height), (0, 0, height / 2), "gray"),),
            welded_to_world=True,
        )
        front = -depth / 2
        hinge = np.array([width / 2, front - door_thickness / 2 - 0.002, 0.0])
        # The door frame sits at the hinge; the panel extends toward -x.
        handle = fridge_handle
        door_parts = (
            _block(
                (width, door_thickness, height - 0.01),
                (-width / 2, 0, height / 2),
                "cyan",
            ),
            *_bar_handle(handle, 0.09, vertical=False),
        )
        door = LinkSpec(
            name="fridge_door", X_OL=RigidTransform(hinge), mass=door_mass, parts=door_parts
        )
        joint = JointSpec(
            name="fridge_hinge",
            type="revolute",
            parent="fridge_cabinet",
            child="fridge_door",
            X_OJ=RigidTransform(hinge),
            axis_O=(0, 0, 1),
            lower=0.0,
            upper=math.radians(110),
            damping=0.05,
        )
        models = [
            (
                model_name,
                model_sdf(model_name=model_name, X_WO=X_WO, links=[cabinet, door], joints=[joint]),
            )
        ]
        if distractors:
            jars = [
                LinkSpec(
                    name=f"{model_name}_jar_{k}",
                    X_OL=RigidTransform([s * (width / 2 + 0.12), -0.02, 0.0]),
                    mass=0.2,
                    parts=(
                        Cylinder(radius=0.035, length=0.12, X_LG=pose((0, 0, 0.06)), texture=tex),
                    ),
                )
                for k, (s, tex) in enumerate(((-1, "green"), (1, "purple")))
            ]
            models.append(_static_model(f"{model_name}_jars", X_WO, jars))
        return models

    return CatalogObject(
        name="refrigerator",
        default_pose=_at(x, y),
        params=params,
        description="refrigerator with a hinged door pulled open by a bar handle, two jars",
        builder=build,
        hook_points={"fridge_handle": ("fridge_door", _hook_point(fridge_handle))},
    )


@register("laptop")
def laptop(
    *,
    width: float = 0.26,
    depth: float = 0.18,
    base_height: float = 0.02,
    screen_thickness: float = 0.01,
    screen_open: float = math.radians(115),
    base_mass: float = 0.6,
    screen_mass: float = 0.2,
    hinge_friction: float | None = None,
    power_supply: bool = True,
    x: float = 0.6,
    y: float = 0.0,
) -> CatalogObject:
    """A laptop (free on the table) with its screen hinged at the back edge.

    q = 0 is closed; the hinge stops at 115 degrees. Like a real laptop's, the
    hinge holds the screen at any opening by dry friction (Drake's joints have none:
    the station adds :class:`systems.joint_friction.JointStiction` for it), so a
    push leaves the screen where it took it. A static power supply lies to the
    right (thesis experiment IV).

    Args:
        width, depth, base_height: the keyboard base, metres.
        screen_thickness: metres.
        screen_open: the screen's default opening, radians, in [0, 115 degrees].
        base_mass, screen_mass: kg.
        hinge_friction: the hinge's dry friction limit, N m; None: 1.5 times the
            screen's largest gravity torque about the hinge (screen_mass * g * depth / 2,
            0.18 N m by default), so it holds anywhere and a fingertip at the screen's
            top edge opens or closes it with about 1.5 N.
        power_supply: add the static power supply.
        x, y: the base centre on the table, metres.
    """
    _check_sizes(width=width, depth=depth, base_height=base_height)
    _check_sizes(screen_thickness=screen_thickness, base_mass=base_mass, screen_mass=screen_mass)
    if hinge_friction is None:
        hinge_friction = 1.5 * screen_mass * 9.81 * depth / 2
    _check_sizes(hinge_friction=hinge_friction)
    if not 0 <= screen_open <= _SCREEN_STOP:
        raise ValueError(
            f"screen_open: expected radians in [0, {_SCREEN_STOP:.3f}], got {screen_open}"
        )
    params = dict(locals())

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        base = LinkSpec(
            name="laptop_keyboard",
            mass=base_mass,
            parts=(_block((width, depth, base_height), (0, 0, base_height / 2), "gray"),),
        )
        hinge = np.array([0.0, depth / 2, base_height])
        screen = LinkSpec(
            name="laptop_screen",
            X_OL=RigidTransform(hinge),
            mass=screen_mass,
            parts=(
                _block(
                    (width, depth, screen_thickness),
                    (0, -depth / 2, screen_thickness / 2 + 0.001),
                    "blue",
                ),
            ),
        )
        joint = JointSpec(
            name="laptop_hinge",
            type="revolute",
            parent="laptop_keyboard",
            child="laptop_screen",
            X_OJ=RigidTransform(hinge),
            axis_O=(-1, 0, 0),
            lower=0.0,
            upper=_SCREEN_STOP,
            damping=0.05,
        )
        models = [
            (
                model_name,
                model_sdf(model_name=model_name, X_WO=X_WO, links=[base, screen], joints=[joint]),
            )
        ]
        if power_supply:
            brick = LinkSpec(
                name=f"{model_name}_power_supply",
                X_OL=RigidTransform([width / 2 + 0.12, -0.06, 0.0]),
                mass=0.3,
                parts=(_block((0.11, 0.06, 0.035), (0, 0, 0.0175), "red"),),
            )
            models.append(_static_model(f"{model_name}_power_supply", X_WO, [brick]))
        return models

    return CatalogObject(
        name="laptop",
        default_pose=_at(x, y),
        params=params,
        description="laptop with a hinged screen and a static power supply (thesis exp. IV)",
        builder=build,
        default_positions={"laptop_hinge": screen_open},
        joint_friction={"laptop_hinge": hinge_friction},
    )


@register("cupboard")
def cupboard(
    *,
    width: float = 0.34,
    depth: float = 0.16,
    height: float = 0.26,
    door_thickness: float = 0.012,
    door_mass: float = 0.2,
    picture_cube: bool = True,
    slide_travel: float | None = None,
    x: float = 0.6,
    y: float = 0.12,
) -> CatalogObject:
    """A cupboard welded to the table with a static left and a sliding right door.

    The right door runs on a track in front of the left one; q > 0 slides it
    toward -x (open). A picture cube stands on the cupboard's left (thesis
    experiment V).

    Args:
        width, depth, height: the cabinet, metres.
        door_thickness: metres.
        door_mass: the sliding door, kg.
        picture_cube: add the static picture cube.
        slide_travel: how far the right door slides open, metres, at most the door's
            width less 5 mm (it then covers the left door); None: the door's width less
            3 cm (0.15 m with the default width).
        x, y: the cabinet centre on the table, metres.
    """
    _check_sizes(width=width, depth=depth, height=height, door_thickness=door_thickness)
    _check_sizes(door_mass=door_mass)
    params = dict(locals())
    door_w = width / 2 + 0.01
    if slide_travel is None:
        slide_travel = door_w - 0.03
    if not (isinstance(slide_travel, int | float) and 0 < slide_travel <= door_w - 0.005):
        raise ValueError(
            f"slide_travel: expected a length in (0, {door_w - 0.005:.3f}] m (the door's width "
            f"less 5 mm), got {slide_travel!r}"
        )
    door_h = height - 0.02
    cupboard_handle = (door_w / 2 - 0.03, -door_thickness / 2, door_h / 2)

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        front = -depth / 2
        cabinet = LinkSpec(
            name="cupboard_cabinet",
            mass=4.0,
            parts=(_block((width, depth, height), (0, 0, height / 2), "gray"),),
            welded_to_world=True,
        )
        left = LinkSpec(
            name="cupboard_left_door",
            X_OL=RigidTransform(
                [-width / 2 + door_w / 2, front - door_thickness / 2 - 0.001, 0.01]
            ),
            mass=door_mass,
            parts=(_block((door_w, door_thickness, door_h), (0, 0, door_h / 2), "green"),),
            welded_to_world=True,
        )
        y_right = front - 1.5 * door_thickness - 0.003
        right_origin = np.array([width / 2 - door_w / 2, y_right, 0.01])
        right = LinkSpec(
            name="cupboard_right_door",
            X_OL=RigidTransform(right_origin),
            mass=door_mass,
            parts=(
                _block((door_w, door_thickness, door_h), (0, 0, door_h / 2), "red"),
                *_bar_handle(cupboard_handle, 0.1, vertical=True),
            ),
        )
        joint = JointSpec(
            name="cupboard_slide",
            type="prismatic",
            parent="cupboard_cabinet",
            child="cupboard_right_door",
            X_OJ=RigidTransform(right_origin),
            axis_O=(-1, 0, 0),
            lower=0.0,
            upper=float(slide_travel),
            damping=1.0,
        )
        models = [
            (
                model_name,
                model_sdf(
                    model_name=model_name, X_WO=X_WO, links=[cabinet, left, right], joints=[joint]
                ),
            )
        ]
        if picture_cube:
            models.append(_picture_cube(model_name, X_WO, (-width / 2 - 0.1, -0.06, 0)))
        return models

    return CatalogObject(
        name="cupboard",
        default_pose=_at(x, y),
        params=params,
        description="cupboard with a static and a sliding door and a picture cube (exp. V)",
        builder=build,
        hook_points={"cupboard_handle": ("cupboard_right_door", _hook_point(cupboard_handle))},
    )


@register("shelf_on_wheels")
def shelf_on_wheels(
    *,
    width: float = 0.30,
    depth: float = 0.18,
    height: float = 0.26,
    board: float = 0.015,
    bottom_mass: float = 0.8,
    top_mass: float = 0.4,
    x: float = 0.6,
    y: float = 0.05,
) -> CatalogObject:
    """A shelf on wheels: bottom part (board, wheels, a box on it) and top part.

    The top part (top board, four posts, a box on it) is welded to the bottom
    part: the thesis found the two rigidly connected (experiment VI). The whole
    shelf is free on the table and rolls on low-friction wheels.

    Args:
        width, depth, height: the shelf's outer size, metres.
        board: the boards' thickness, metres.
        bottom_mass, top_mass: kg.
        x, y: the shelf centre on the table, metres.
    """
    _check_sizes(width=width, depth=depth, height=height, board=board)
    _check_sizes(bottom_mass=bottom_mass, top_mass=top_mass)
    params = dict(locals())
    wheel_r = 0.02

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        z0 = 2 * wheel_r
        wheels = tuple(
            Cylinder(
                radius=wheel_r,
                length=0.015,
                X_LG=RigidTransform(
                    RotationMatrix.MakeXRotation(math.pi / 2),
                    [sx * (width / 2 - 0.03), sy * (depth / 2 - 0.03), wheel_r],
                ),
                rgba=(0.1, 0.1, 0.1, 1),
            )
            for sx in (-1, 1)
            for sy in (-1, 1)
        )
        bottom = LinkSpec(
            name="shelf_bottom",
            mass=bottom_mass,
            parts=(
                _block((width, depth, board), (0, 0, z0 + board / 2), "wood"),
                _block((0.16, 0.10, 0.08), (-0.04, -0.01, z0 + board + 0.04), "blue"),
                *wheels,
            ),
        )
        z_top = height - board
        post_h = z_top - z0 - board
        posts = tuple(
            _block(
                (0.02, 0.02, post_h),
                (sx * (width / 2 - 0.01), sy * (depth / 2 - 0.01), z0 + board + post_h / 2),
                "gray",
                collision=False,
            )
            for sx in (-1, 1)
            for sy in (-1, 1)
        )
        top = LinkSpec(
            name="shelf_top",
            mass=top_mass,
            parts=(
                _block((width, depth, board), (0, 0, z_top + board / 2), "wood"),
                _block((0.14, 0.08, 0.06), (0.05, 0.0, height + 0.03), "purple"),
                *posts,
            ),
        )
        weld = JointSpec(name="shelf_weld", type="fixed", parent="shelf_bottom", child="shelf_top")
        text = model_sdf(
            model_name=model_name,
            X_WO=X_WO,
            links=[bottom, top],
            joints=[weld],
            mu_static=0.12,
            mu_dynamic=0.1,
        )
        return [(model_name, text)]

    return CatalogObject(
        name="shelf_on_wheels",
        default_pose=_at(x, y),
        params=params,
        description="shelf on wheels, top and bottom parts welded (thesis exp. VI)",
        builder=build,
    )


@register("toy_train")
def toy_train(
    *,
    engine_length: float = 0.18,
    car_length: float = 0.17,
    width: float = 0.09,
    height: float = 0.08,
    engine_mass: float = 0.3,
    car_mass: float = 0.2,
    tokens: bool = True,
    x: float = 0.6,
    y: float = 0.0,
) -> CatalogObject:
    """A toy train: engine and car coupled by a vertical revolute joint.

    Both are free on the table; the car hangs on the engine's coupling (thesis
    experiment VII). Three static game tokens stand in front.

    Args:
        engine_length, car_length, width, height: metres.
        engine_mass, car_mass: kg.
        tokens: add the three static game tokens.
        x, y: the coupling point on the table, metres.
    """
    _check_sizes(engine_length=engine_length, car_length=car_length, width=width, height=height)
    _check_sizes(engine_mass=engine_mass, car_mass=car_mass)
    params = dict(locals())
    gap = 0.03

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        engine = LinkSpec(
            name="train_engine",
            X_OL=RigidTransform([gap / 2 + engine_length / 2, 0, 0]),
            mass=engine_mass,
            parts=(
                _block((engine_length, width, height * 0.7), (0, 0, height * 0.35), "red"),
                _block(
                    (engine_length * 0.4, width * 0.9, height * 0.5),
                    (-engine_length * 0.25, 0, height * 0.95),
                    "yellow",
                ),
            ),
        )
        car = LinkSpec(
            name="train_car",
            X_OL=RigidTransform([-gap / 2 - car_length / 2, 0, 0]),
            mass=car_mass,
            parts=(
                _block((car_length, width, height), (0, 0, height / 2), "green"),
                _block(
                    (gap + 0.01, 0.015, 0.015),
                    (car_length / 2 + gap / 2, 0, 0.02),
                    None,
                    rgba=(0.2, 0.2, 0.2, 1),
                    collision=False,
                ),
            ),
        )
        joint = JointSpec(
            name="train_coupling",
            type="revolute",
            parent="train_engine",
            child="train_car",
            X_OJ=RigidTransform([0, 0, 0.02]),
            axis_O=(0, 0, 1),
            lower=-math.radians(60),
            upper=math.radians(60),
            damping=0.02,
        )
        models = [
            (
                model_name,
                model_sdf(model_name=model_name, X_WO=X_WO, links=[engine, car], joints=[joint]),
            )
        ]
        if tokens:
            pieces = [
                LinkSpec(
                    name=f"{model_name}_token_{k}",
                    X_OL=RigidTransform([dx, -0.16, 0.0]),
                    mass=0.02,
                    parts=(
                        Cylinder(radius=0.025, length=0.05, X_LG=pose((0, 0, 0.025)), texture=tex),
                    ),
                )
                for k, (dx, tex) in enumerate(((-0.15, "blue"), (0.0, "purple"), (0.15, "cyan")))
            ]
            models.append(_static_model(f"{model_name}_tokens", X_WO, pieces))
        return models

    return CatalogObject(
        name="toy_train",
        default_pose=_at(x, y),
        params=params,
        description="toy train engine + car with a revolute coupling, three game tokens",
        builder=build,
    )


@register("tricycle")
def tricycle(
    *,
    wheel_radius: float = 0.09,
    wheel_width: float = 0.03,
    frame_length: float = 0.26,
    frame_mass: float = 0.5,
    wheel_mass: float = 0.15,
    x: float = 0.6,
    y: float = 0.05,
) -> CatalogObject:
    """A toy tricycle: a frame on two rear skids and a front wheel on an axle.

    The wheel's plane faces the camera; its axle is horizontal along world y
    (thesis experiment VIII: the arm pushes the tricycle sideways, the wheel
    rolls). Both bodies are free on the table.

    Args:
        wheel_radius, wheel_width: metres.
        frame_length: the frame's length along x, metres.
        frame_mass, wheel_mass: kg.
        x, y: the frame centre on the table, metres.
    """
    _check_sizes(wheel_radius=wheel_radius, wheel_width=wheel_width, frame_length=frame_length)
    _check_sizes(frame_mass=frame_mass, wheel_mass=wheel_mass)
    params = dict(locals())
    r = wheel_radius

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        axle = np.array([frame_length / 2, 0.0, r])
        frame = LinkSpec(
            name="tricycle_frame",
            mass=frame_mass,
            parts=(
                # Rear skids (low rear wheels) and the body.
                _block((0.05, 0.2, 0.04), (-frame_length / 2 + 0.03, 0, 0.02), "gray"),
                _block((frame_length, 0.06, 0.04), (0, 0, r + 0.04), "red"),
                _block((0.09, 0.09, 0.07), (-0.04, 0, r + 0.095), "yellow"),
                _block(
                    (0.03, 0.03, r + 0.07),
                    (frame_length / 2, 0.045, r + 0.035),
                    "gray",
                    collision=False,
                ),
            ),
        )
        spoke = 1.9 * r
        wheel = LinkSpec(
            name="tricycle_wheel",
            X_OL=RigidTransform(axle),
            mass=wheel_mass,
            parts=(
                Cylinder(
                    radius=r,
                    length=wheel_width,
                    X_LG=RigidTransform(RotationMatrix.MakeXRotation(math.pi / 2), [0, 0, 0]),
                    rgba=(0.1, 0.1, 0.1, 1),
                ),
                # A textured star of thin plates on the camera-side face.
                *(
                    Box(
                        size=(spoke, 0.002, 0.85 * r),
                        X_LG=RigidTransform(
                            RotationMatrix.MakeYRotation(k * math.pi / 4),
                            [0, -wheel_width / 2 - 0.0015 - 0.0015 * k, 0],
                        ),
                        texture=("orange", "yellow")[k % 2],
                        collision=False,
                    )
                    for k in range(4)
                ),
            ),
        )
        joint = JointSpec(
            name="tricycle_axle",
            type="revolute",
            parent="tricycle_frame",
            child="tricycle_wheel",
            X_OJ=RigidTransform(axle),
            axis_O=(0, 1, 0),
            lower=-1e4,
            upper=1e4,
            damping=0.001,
        )
        text = model_sdf(model_name=model_name, X_WO=X_WO, links=[frame, wheel], joints=[joint])
        return [(model_name, text)]

    return CatalogObject(
        name="tricycle",
        default_pose=_at(x, y),
        params=params,
        description="tricycle frame with a front wheel on a horizontal axle (exp. VIII)",
        builder=build,
    )


@register("elevator")
def elevator(
    *,
    door_width: float = 0.12,
    door_height: float = 0.28,
    door_thickness: float = 0.03,
    door_mass: float = 0.2,
    door_open: float = 0.03,
    x: float = 0.6,
    y: float = 0.12,
) -> CatalogObject:
    """An elevator: a wall welded to the table with two doors sliding apart.

    The left door slides toward -x, the right one toward +x (q > 0 opens
    both); a call button sits on the wall (thesis experiment IX: the doors move
    when the button is pressed; here a scripted push or force moves them). The doors
    start ajar by ``door_open`` each and stand thick enough in front of the wall that
    the 30 mm fingertip can reach into the gap between them and push a door open by
    its edge (closed, with thin doors, no fingertip push could open them).

    Args:
        door_width, door_height, door_thickness: each door, metres.
        door_mass: kg.
        door_open: how far each door starts open, metres.
        x, y: the doorway centre on the table, metres.
    """
    _check_sizes(door_width=door_width, door_height=door_height, door_thickness=door_thickness)
    _check_sizes(door_mass=door_mass)
    if not (math.isfinite(door_open) and 0.0 <= door_open < door_width - 0.01):
        raise ValueError(
            f"door_open: expected a value in [0, {door_width - 0.01:.3f}) m, got {door_open!r}"
        )
    params = dict(locals())
    side = door_width + 0.02
    wall_w = 2 * door_width + 2 * side
    wall_h = door_height + 0.05
    wall_d = 0.03

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        wall = LinkSpec(
            name="elevator_frame",
            mass=3.0,
            parts=(
                _block((side, wall_d, wall_h), (-wall_w / 2 + side / 2, 0, wall_h / 2), "gray"),
                _block((side, wall_d, wall_h), (wall_w / 2 - side / 2, 0, wall_h / 2), "gray"),
                _block(
                    (2 * door_width, wall_d, wall_h - door_height),
                    (0, 0, door_height + (wall_h - door_height) / 2),
                    "gray",
                ),
                _block(
                    (2 * door_width, 0.005, door_height),
                    (0, wall_d / 2, door_height / 2),
                    None,
                    rgba=(0.05, 0.05, 0.05, 1),
                    collision=False,
                ),
                _block(
                    (0.025, 0.01, 0.025),
                    (wall_w / 2 - side / 2, -wall_d / 2 - 0.005, 0.15),
                    None,
                    rgba=(0.9, 0.8, 0.1, 1),
                    collision=False,
                ),
            ),
            welded_to_world=True,
        )
        y_door = -wall_d / 2 - door_thickness / 2 - 0.004
        links = [wall]
        joints = []
        for name, sign, texture in (("left", -1, "blue"), ("right", 1, "orange")):
            origin = np.array([sign * door_width / 2, y_door, 0.002])
            links.append(
                LinkSpec(
                    name=f"elevator_{name}_door",
                    X_OL=RigidTransform(origin),
                    mass=door_mass,
                    parts=(
                        _block(
                            (door_width - 0.002, door_thickness, door_height),
                            (0, 0, door_height / 2),
                            texture,
                        ),
                    ),
                )
            )
            joints.append(
                JointSpec(
                    name=f"elevator_{name}_slide",
                    type="prismatic",
                    parent="elevator_frame",
                    child=f"elevator_{name}_door",
                    X_OJ=RigidTransform(origin),
                    axis_O=(sign, 0, 0),
                    lower=0.0,
                    upper=door_width - 0.01,
                    damping=1.0,
                )
            )
        text = model_sdf(model_name=model_name, X_WO=X_WO, links=links, joints=joints)
        return [(model_name, text)]

    return CatalogObject(
        name="elevator",
        default_pose=_at(x, y),
        params=params,
        description="elevator wall with two doors sliding apart (thesis exp. IX)",
        builder=build,
        default_positions={
            "elevator_left_slide": door_open,
            "elevator_right_slide": door_open,
        },
    )


@register("drawers")
def drawers(
    *,
    width: float = 0.30,
    depth: float = 0.20,
    height: float = 0.24,
    frame_mass: float = 1.5,
    drawer_mass: float = 0.3,
    x: float = 0.6,
    y: float = 0.2,
    glide_friction: float | None = None,
    slide_friction: float | None = 1.0,
) -> CatalogObject:
    """A set of two drawers in a cabinet that is itself free on the table.

    Each drawer slides toward the camera (-y, q > 0 opens) and has a bar
    handle to hook from behind (thesis experiment X: open the bottom drawer,
    the top one, then slide the whole set). The cabinet stands at y = 0.2 m, where
    -y is also toward the arm: a *pull* opens a drawer.

    ``glide_friction`` stands the cabinet on low-friction glides (felt or PTFE furniture
    glides on a wooden top, about 0.1-0.25), modelled as the friction of its box: with the
    table's 0.5, 0.125 makes a combined 0.2. It is off by default (the catalog's friction,
    0.4 dynamic): with 0.125 the cabinet slid under the discovery pull of the drawers task
    (``benchmarks/tasks.py`` drawers seed 0: infeasible, 50 mm off, where the catalog's
    friction reached 4.2 mm in one push). What it is for: the plant's SAP contact
    approximation: its documented "gliding" artifact (Drake's
    ``DiscreteContactApproximation``) makes a body sliding at ``v_t`` rise off its support
    at ``mu v_t`` while in contact (measured here: 6.1-6.2 mm/s at 31 mm/s with mu 0.2).
    The stiff cabinet (3.4 um of static penetration at the scene's 1e7 Pa) rises out of
    contact within a step or two, falls and lands at 2-3 times its weight, and the
    friction of each landing comes back through the push: with the catalog's 0.4 (0.44
    combined) a push into a closed drawer peaked at 21.4 N for a 15 N cap, with 0.125
    at 7.2 N. A softer cabinet is no cure: at 1e5 Pa it tilts on its own compliance
    under the drawers' weight until they slide out by themselves.

    Like real drawers on wooden runners, each slide holds its drawer by dry friction
    (``slide_friction``; Drake's joints have none: the station adds
    :class:`systems.joint_friction.JointStiction`). With the joints' viscous damping
    alone the drawers crept open by themselves at 0.4-0.5 mm/s (measured in the drawers
    task: 3.7 mm during one push's approach), so a push re-perceived exactly still left
    the drawer millimetres off by the time the next one was planned.

    Args:
        width, depth, height: the cabinet, metres.
        frame_mass, drawer_mass: kg.
        x, y: the cabinet centre on the table, metres.
        glide_friction: the cabinet box's friction coefficient (static and dynamic), or
            None for the catalog's.
        slide_friction: each drawer slide's dry friction limit, N (about a 0.3 kg drawer's
            weight times a wooden runner's 0.3), or None for none (viscous damping only).
    """
    _check_sizes(width=width, depth=depth, height=height)
    _check_sizes(frame_mass=frame_mass, drawer_mass=drawer_mass)
    if glide_friction is not None:
        _check_sizes(glide_friction=glide_friction)
    if slide_friction is not None:
        _check_sizes(slide_friction=slide_friction)
    params = dict(locals())
    plinth = 0.02
    drawer_h = (height - plinth - 0.03) / 2
    front_t = 0.015
    drawer_handle = (0.0, -front_t / 2, drawer_h / 2)

    def build(model_name: str, X_WO: RigidTransform) -> list[ModelText]:
        frame = LinkSpec(
            name="drawers_frame",
            mass=frame_mass,
            parts=(
                Box(
                    size=(width, depth, height),
                    X_LG=pose((0, 0, height / 2)),
                    texture="gray",
                    friction=None
                    if glide_friction is None
                    else Friction(mu_static=glide_friction, mu_dynamic=glide_friction),
                ),
            ),
        )
        links = [frame]
        joints = []
        for k, (name, texture) in enumerate((("bottom", "green"), ("top", "red"))):
            z = plinth + 0.01 + k * (drawer_h + 0.01)
            origin = np.array([0.0, -depth / 2 - front_t / 2 - 0.002, z])
            fw = width - 0.03
            links.append(
                LinkSpec(
                    name=f"drawer_{name}",
                    X_OL=RigidTransform(origin),
                    mass=drawer_mass,
                    parts=(
                        _block((fw, front_t, drawer_h), (0, 0, drawer_h / 2), texture),
                        # The drawer's box, hidden inside the cabinet while closed.
                        _block(
                            (fw - 0.02, depth - 0.03, drawer_h - 0.02),
                            (0, front_t / 2 + (depth - 0.03) / 2, drawer_h / 2),
                            "wood",
                            collision=False,
                        ),
                        *_bar_handle(drawer_handle, 0.12, vertical=False),
                    ),
                )
            )
            joints.append(
                JointSpec(
                    name=f"drawer_{name}_slide",
                    type="prismatic",
                    parent="drawers_frame",
                    child=f"drawer_{name}",
                    X_OJ=RigidTransform(origin),
                    axis_O=(0, -1, 0),
                    lower=0.0,
                    upper=depth - 0.05,
                    damping=1.0,
                )
            )
        text = model_sdf(model_name=model_name, X_WO=X_WO, links=links, joints=joints)
        return [(model_name, text)]

    return CatalogObject(
        name="drawers",
        default_pose=_at(x, y),
        params=params,
        description="set of two drawers (bar handles) in a free cabinet (thesis exp. X)",
        builder=build,
        hook_points={
            f"drawer_{name}_handle": (f"drawer_{name}", _hook_point(drawer_handle))
            for name in ("bottom", "top")
        },
        joint_friction={}
        if slide_friction is None
        else {f"drawer_{name}_slide": slide_friction for name in ("bottom", "top")},
    )
