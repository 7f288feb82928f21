"""Synthetic feature tracks from known articulated motions seen by a pinhole camera.

This module builds test data with a known answer for every perception factor:
rigid bodies carry 3-D point features, joints move them along known
trajectories, and a pinhole camera projects them into images. The result is a
:class:`~perception.evidence.FeatureTracks` exactly like the one the LK tracker
produces, plus the ground truth (per-feature body labels, 3-D trajectories,
body poses and joint parameters in the camera frame).

Conventions
-----------
* The *scene frame* ``W`` is the world of the shared conventions: z up, the
  table top is the plane z = 0.
* Bodies are given by their points ``points_W`` (M, 3) in the scene frame at the
  *base configuration* (every joint coordinate 0, every free pose identity).
* A joint's ``axis_W`` and ``point_W`` are expressed in the scene frame at the
  base configuration. The joint moves the child relative to the parent: the
  child's motion is ``D_child(t) = D_parent(t) @ M(q(t))``, where ``D`` is the
  rigid motion of a body from its base pose (``p_W(t) = D(t) @ p_W(0)``) and
  ``M(q)`` is the rotation by ``q`` radians about the line (``point_W``,
  ``axis_W``) for a revolute joint, the translation by ``q`` metres along
  ``axis_W`` for a prismatic joint, and the identity for a rigid joint.
  A ``"free"`` joint (ground truth type ``"disconnected"``) gives the child an
  independent motion ``D_child(t) = pose(t)`` from a (T, 4, 4) trajectory in the
  scene frame; its parent is ignored for the motion.
* Bodies that are no joint's child do not move (a static background or a
  body at rest).
* The camera ``C`` follows Drake's convention: +z forward, +x right, +y down;
  ``X_WC`` is its pose in the scene. Pixels: ``u = fx x/z + cx``, ``v = fy y/z + cy``.

Bad features (thesis 6.2.1: features "jump between image regions, are lost,
swapped, or drift along edges") are simulated as:

* ``jump``: from a random frame on, the feature follows a point of another
  body (or another point of its own body when there is only one body);
* ``drift``: the image position drifts away from the true projection at a
  random constant rate of 0.5 to 2 px per frame in a random direction;
* ``swap``: two features exchange their tracks from a random frame on.

Bad features get the label -1. Lost features end early (valid False from a
random frame on, never valid again). A feature that leaves the image or goes
behind the camera is lost from that frame on, as an LK tracker would lose it.
Features not visible in the first frame are dropped from the output, because
a tracker only detects features it sees in the first frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from perception.evidence import FeatureTracks, as_frozen_array

__all__ = [
    "JOINT_KINDS",
    "SyntheticBody",
    "SyntheticCamera",
    "SyntheticJoint",
    "SyntheticJointTruth",
    "SyntheticMotion",
    "SyntheticScene",
    "SyntheticSequence",
    "box_points",
    "default_camera",
    "door_scene",
    "drawer_scene",
    "generate",
    "laptop_scene",
    "look_at",
    "match_planar_structure",
    "StructureMatch",
    "planar_chain_scene",
    "plane_points",
    "prismatic_pair_scene",
    "random_motion",
    "rotation_about_axis",
    "scissors_scene",
    "top_down_camera",
]

#: Joint kinds the generator understands.
JOINT_KINDS = ("revolute", "prismatic", "rigid", "free")

#: Bad-feature kinds, in the order of the codes in ``SyntheticSequence.bad_kind``.
BAD_KINDS = ("good", "jump", "drift", "swap")


# --------------------------------------------------------------------------- geometry helpers


def rotation_about_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    """Returns the 3x3 rotation by ``angle`` radians about the unit vector ``axis``.

    Args:
        axis: (3,) direction (normalized here).
        angle: radians, right-handed about ``axis``.

    Raises:
        ValueError: if ``axis`` is zero or not finite.
    """
    a = as_frozen_array("axis", axis, shape=(3,), finite=True)
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise ValueError(f"axis: expected a non-zero direction, got {a}")
    k = a / n
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * Kx + (1.0 - np.cos(angle)) * (Kx @ Kx)


def _transform(R: np.ndarray | None = None, p: np.ndarray | None = None) -> np.ndarray:
    X = np.eye(4)
    if R is not None:
        X[:3, :3] = R
    if p is not None:
        X[:3, 3] = p
    return X


def look_at(p_WC: np.ndarray, p_WT: np.ndarray, up_W: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Returns the 4x4 pose ``X_WC`` of a camera at ``p_WC`` looking at ``p_WT``.

    The camera frame is Drake's: +z towards the target, +x right, +y down in
    the image, with ``up_W`` up in the image.

    Args:
        p_WC: (3,) camera position in the scene frame, metres.
        p_WT: (3,) target point in the scene frame, metres.
        up_W: (3,) the scene direction that should appear up in the image.

    Raises:
        ValueError: if the target coincides with the camera or the viewing
            direction is parallel to ``up_W``.
    """
    p = as_frozen_array("p_WC", p_WC, shape=(3,), finite=True)
    t = as_frozen_array("p_WT", p_WT, shape=(3,), finite=True)
    up = as_frozen_array("up_W", up_W, shape=(3,), finite=True)
    z = t - p
    if np.linalg.norm(z) < 1e-9:
        raise ValueError(f"p_WT: the target must differ from the camera position {p}")
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"up_W: {up} is parallel to the viewing direction {z}")
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return _transform(np.column_stack([x, y, z]), p)


def box_points(
    size: tuple[float, float, float],
    num: int,
    rng: np.random.Generator,
    *,
    faces: str = "all",
) -> np.ndarray:
    """Samples points uniformly on the surface of a box centred at the origin.

    Args:
        size: (sx, sy, sz) edge lengths, metres (> 0).
        num: how many points.
        rng: the random generator.
        faces: ``"all"`` for the whole surface (area weighted) or ``"top"`` for
            the +z face only.

    Returns:
        (num, 3) points in the box frame, metres.

    Raises:
        ValueError: for non-positive sizes, negative ``num`` or unknown ``faces``.
    """
    s = as_frozen_array("size", size, shape=(3,), finite=True)
    if np.any(s <= 0):
        raise ValueError(f"size: expected positive edge lengths in m, got {s}")
    if num < 0:
        raise ValueError(f"num: expected >= 0, got {num}")
    if faces not in ("all", "top"):
        raise ValueError(f"faces: expected 'all' or 'top', got {faces!r}")
    half = s / 2.0
    if faces == "top":
        xy = rng.uniform(-half[:2], half[:2], size=(num, 2))
        return np.column_stack([xy, np.full(num, half[2])])
    # Faces: (normal axis, sign); area of the face normal to axis a = product of the others.
    areas = np.array([s[1] * s[2], s[0] * s[2], s[0] * s[1]])
    probs = np.repeat(areas, 2) / (2.0 * areas.sum())
    face = rng.choice(6, size=num, p=probs)
    pts = rng.uniform(-half, half, size=(num, 3))
    axis = face // 2
    sign = np.where(face % 2 == 0, 1.0, -1.0)
    pts[np.arange(num), axis] = sign * half[axis]
    return pts


def plane_points(size: tuple[float, float], num: int, rng: np.random.Generator) -> np.ndarray:
    """Samples points uniformly on the rectangle ``|x| <= sx/2, |y| <= sy/2, z = 0``.

    Args:
        size: (sx, sy) metres (> 0).
        num: how many points.
        rng: the random generator.

    Returns:
        (num, 3) points, metres.
    """
    s = as_frozen_array("size", size, shape=(2,), finite=True)
    if np.any(s <= 0):
        raise ValueError(f"size: expected positive sizes in m, got {s}")
    if num < 0:
        raise ValueError(f"num: expected >= 0, got {num}")
    xy = rng.uniform(-s / 2, s / 2, size=(num, 2))
    return np.column_stack([xy, np.zeros(num)])


def _place(points: np.ndarray, X: np.ndarray) -> np.ndarray:
    return points @ X[:3, :3].T + X[:3, 3]


# --------------------------------------------------------------------------- scene description


@dataclass(frozen=True, kw_only=True)
class SyntheticBody:
    """A rigid body carrying point features.

    Fields:
        name: a unique name.
        points_W: (M, 3) feature points in the scene frame at the base
            configuration, metres.
        static: True for a background that never moves (it may not be a joint's child).
        color: (3,) uint8 RGB base colour of the body's features.
    """

    name: str
    points_W: np.ndarray
    static: bool = False
    color: tuple[int, int, int] = (128, 128, 128)

    def __post_init__(self):
        object.__setattr__(
            self,
            "points_W",
            as_frozen_array("points_W", self.points_W, shape=(None, 3), finite=True),
        )
        c = as_frozen_array("color", self.color, dtype=np.int64, shape=(3,))
        if np.any(c < 0) or np.any(c > 255):
            raise ValueError(f"color: expected RGB values in [0, 255], got {c}")
        object.__setattr__(self, "color", tuple(int(v) for v in c))


@dataclass(frozen=True, kw_only=True)
class SyntheticJoint:
    """A joint that moves ``child`` relative to ``parent``.

    Fields:
        name: unique joint name (the key of its trajectory in ``SyntheticMotion``).
        type: one of ``JOINT_KINDS``: "revolute", "prismatic", "rigid", "free".
        parent: index of the parent body in the scene, or -1 for the world.
        child: index of the child body.
        axis_W: (3,) unit axis in the scene frame at the base configuration
            (revolute and prismatic; normalized on construction).
        point_W: (3,) a point on the revolute axis, scene frame, metres.
    """

    name: str
    type: str
    parent: int
    child: int
    axis_W: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    point_W: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        if self.type not in JOINT_KINDS:
            raise ValueError(f"type: expected one of {JOINT_KINDS}, got {self.type!r}")
        a = np.array(as_frozen_array("axis_W", self.axis_W, shape=(3,), finite=True))
        n = float(np.linalg.norm(a))
        if n < 1e-12:
            raise ValueError(f"axis_W: expected a non-zero axis, got {a}")
        object.__setattr__(self, "axis_W", as_frozen_array("axis_W", a / n))
        object.__setattr__(
            self, "point_W", as_frozen_array("point_W", self.point_W, shape=(3,), finite=True)
        )


@dataclass(frozen=True, kw_only=True)
class SyntheticScene:
    """Bodies and the joints between them (a forest rooted at unmoved bodies).

    Fields:
        bodies: the bodies, indexed 0..B-1.
        joints: the joints; every body is the child of at most one joint and
            joints form no cycle.
        planar: True when every body lies in a plane parallel to the table and
            every joint moves in that plane (a chapter-6 scene).
    """

    bodies: tuple[SyntheticBody, ...]
    joints: tuple[SyntheticJoint, ...] = ()
    planar: bool = False

    def __post_init__(self):
        bodies = tuple(self.bodies)
        joints = tuple(self.joints)
        if not bodies:
            raise ValueError("bodies: expected at least one body")
        names = [j.name for j in joints]
        if len(set(names)) != len(names):
            raise ValueError(f"joints: joint names must be unique, got {names}")
        children = [j.child for j in joints]
        if len(set(children)) != len(children):
            raise ValueError(f"joints: a body may be the child of one joint only, got {children}")
        for i, j in enumerate(joints):
            if not 0 <= j.child < len(bodies):
                raise ValueError(f"joints[{i}].child: {j.child} is not a body index")
            if not -1 <= j.parent < len(bodies) or j.parent == j.child:
                raise ValueError(f"joints[{i}].parent: {j.parent} is not a valid parent")
            if bodies[j.child].static:
                raise ValueError(f"joints[{i}].child: body {j.child} is static and cannot move")
        object.__setattr__(self, "bodies", bodies)
        object.__setattr__(self, "joints", joints)
        self._order()  # Raises on cycles.

    def _order(self) -> list[int]:
        """Joint indices ordered so that every parent's joint comes first."""
        by_child = {j.child: k for k, j in enumerate(self.joints)}
        order: list[int] = []
        state: dict[int, int] = {}

        def visit(k: int) -> None:
            if state.get(k) == 2:
                return
            if state.get(k) == 1:
                raise ValueError("joints: the joints form a cycle")
            state[k] = 1
            parent = self.joints[k].parent
            if parent in by_child:
                visit(by_child[parent])
            state[k] = 2
            order.append(k)

        for k in range(len(self.joints)):
            visit(k)
        return order

    @property
    def num_bodies(self) -> int:
        return len(self.bodies)


@dataclass(frozen=True, kw_only=True)
class SyntheticMotion:
    """Joint trajectories over T frames.

    Fields:
        t: (T,) strictly increasing timestamps, seconds.
        q: joint name -> (T,) coordinate (radians or metres) for revolute and
            prismatic joints; missing joints stay at 0.
        poses: joint name -> (T, 4, 4) motion in the scene frame for free joints
            (``D(t)`` with ``p_W(t) = D(t) @ p_W(0)``); missing ones stay identity.
    """

    t: np.ndarray
    q: dict[str, np.ndarray] = field(default_factory=dict)
    poses: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        t = as_frozen_array("t", self.t, shape=(None,), finite=True)
        if t.shape[0] < 1:
            raise ValueError("t: expected at least one frame")
        if np.any(np.diff(t) <= 0):
            raise ValueError("t: timestamps must be strictly increasing")
        T = t.shape[0]
        q = {k: as_frozen_array(f"q[{k!r}]", v, shape=(T,), finite=True) for k, v in self.q.items()}
        poses = {
            k: as_frozen_array(f"poses[{k!r}]", v, shape=(T, 4, 4), finite=True)
            for k, v in self.poses.items()
        }
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "poses", poses)

    @property
    def num_frames(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True, kw_only=True)
class SyntheticCamera:
    """A pinhole camera.

    Fields:
        K: (3, 3) intrinsics.
        width, height: image size in pixels.
        X_WC: (4, 4) camera pose in the scene frame (Drake camera convention).
    """

    K: np.ndarray
    width: int
    height: int
    X_WC: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "K", as_frozen_array("K", self.K, shape=(3, 3), finite=True))
        object.__setattr__(
            self, "X_WC", as_frozen_array("X_WC", self.X_WC, shape=(4, 4), finite=True)
        )
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"width, height: expected positive, got {self.width}x{self.height}")


def _intrinsics(width: int, height: int, fov_y_deg: float) -> np.ndarray:
    # Same as Drake's CameraInfo(width, height, fov_y): square pixels, centre at (w/2-0.5, h/2-0.5).
    f = height / 2.0 / np.tan(np.radians(fov_y_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0 - 0.5], [0.0, f, height / 2.0 - 0.5], [0.0, 0.0, 1.0]])


def default_camera(
    *, width: int = 640, height: int = 480, fov_y_deg: float = 45.0
) -> SyntheticCamera:
    """The project's default camera: at (0.6, -0.8, 0.75) looking at (0.6, 0, 0.05), z up.

    Args:
        width, height: image size, pixels.
        fov_y_deg: vertical field of view, degrees.
    """
    X_WC = look_at(np.array([0.6, -0.8, 0.75]), np.array([0.6, 0.0, 0.05]))
    return SyntheticCamera(
        K=_intrinsics(width, height, fov_y_deg), width=width, height=height, X_WC=X_WC
    )


def top_down_camera(
    *,
    center_W: tuple[float, float, float] = (0.6, 0.0, 0.0),
    height_m: float = 0.8,
    width: int = 640,
    height: int = 480,
    fov_y_deg: float = 45.0,
) -> SyntheticCamera:
    """An overhead camera looking straight down at ``center_W`` (the planar setting of ch. 6).

    Image right is scene +x, image down is scene -y.

    Args:
        center_W: (3,) the point on the table below the camera, metres.
        height_m: camera height above ``center_W``, metres.
        width, height: image size, pixels.
        fov_y_deg: vertical field of view, degrees.
    """
    c = np.asarray(center_W, dtype=float)
    if height_m <= 0:
        raise ValueError(f"height_m: expected a positive height in m, got {height_m}")
    X_WC = look_at(c + np.array([0.0, 0.0, height_m]), c, up_W=np.array([0.0, 1.0, 0.0]))
    return SyntheticCamera(
        K=_intrinsics(width, height, fov_y_deg), width=width, height=height, X_WC=X_WC
    )


# --------------------------------------------------------------------------- output


@dataclass(frozen=True, kw_only=True)
class SyntheticJointTruth:
    """Ground truth of one joint, camera frame.

    Fields:
        name: the joint's name.
        type: "revolute", "prismatic", "rigid" or "disconnected" (for free joints).
        parent, child: body indices (parent -1 = world).
        axis_C: (3,) unit axis in the camera frame at the base configuration
            (NaN for rigid and disconnected).
        point_C: (3,) point on a revolute axis, camera frame, metres (NaN otherwise).
        q: (T,) the joint coordinate per frame (zeros for rigid/disconnected).
    """

    name: str
    type: str
    parent: int
    child: int
    axis_C: np.ndarray
    point_C: np.ndarray
    q: np.ndarray


@dataclass(frozen=True, kw_only=True)
class SyntheticSequence:
    """Synthetic feature tracks and their ground truth.

    Fields:
        tracks: the observed ``FeatureTracks`` (noisy, with bad and lost features).
        labels: (N,) int64 true body index per feature; -1 for bad features.
        source_body: (N,) int64 the body each feature was sampled on (also for bad ones).
        bad_kind: (N,) int64 code into ``BAD_KINDS`` (0 good, 1 jump, 2 drift, 3 swap).
        lost: (N,) bool True for features that were made to end early (not
            counting those that left the image).
        points_C: (N, T, 3) the true 3-D position of the point each feature
            shows (for bad features: the point its corrupted track follows,
            except drift, which has no 3-D meaning: the undrifted point), camera
            frame, metres, noise free, also where not valid.
        body_poses_C: (B, T, 4, 4) ``X_CB(t)``: each body's pose in the camera
            frame, with the body frame equal to the scene frame at the base
            configuration (so ``p_C(t) = X_CB(t) @ p_W(0)``).
        body_names: (B,) names.
        static: (B,) bool, the static bodies.
        joints: ground truth per joint.
        scene: the scene that was used.
        camera: the camera that was used.
    """

    tracks: FeatureTracks
    labels: np.ndarray
    source_body: np.ndarray
    bad_kind: np.ndarray
    lost: np.ndarray
    points_C: np.ndarray
    body_poses_C: np.ndarray
    body_names: tuple[str, ...]
    static: np.ndarray
    joints: tuple[SyntheticJointTruth, ...]
    scene: SyntheticScene
    camera: SyntheticCamera

    @property
    def num_bodies(self) -> int:
        return len(self.body_names)


# --------------------------------------------------------------------------- generation


def _joint_motion(joint: SyntheticJoint, q: float) -> np.ndarray:
    if joint.type == "revolute":
        R = rotation_about_axis(joint.axis_W, q)
        p = joint.point_W - R @ joint.point_W
        return _transform(R, p)
    if joint.type == "prismatic":
        return _transform(None, q * joint.axis_W)
    return np.eye(4)


def body_motions(scene: SyntheticScene, motion: SyntheticMotion) -> np.ndarray:
    """Returns (B, T, 4, 4) ``D_b(t)``: each body's motion from its base pose, scene frame.

    ``p_W(t) = D_b(t) @ p_W(0)`` for every point of body b.

    Raises:
        ValueError: if ``motion`` names a joint the scene lacks, or gives a
            ``q`` to a free joint or a pose to a 1-dof joint.
    """
    names = {j.name: j for j in scene.joints}
    for k in motion.q:
        if k not in names or names[k].type not in ("revolute", "prismatic"):
            raise ValueError(f"motion.q: {k!r} is not a revolute or prismatic joint of the scene")
    for k in motion.poses:
        if k not in names or names[k].type != "free":
            raise ValueError(f"motion.poses: {k!r} is not a free joint of the scene")
    T = motion.num_frames
    D = np.tile(np.eye(4), (scene.num_bodies, T, 1, 1))
    for k in scene._order():
        j = scene.joints[k]
        for ti in range(T):
            if j.type == "free":
                D[j.child, ti] = motion.poses[j.name][ti] if j.name in motion.poses else np.eye(4)
                continue
            parent = np.eye(4) if j.parent < 0 else D[j.parent, ti]
            q = motion.q[j.name][ti] if j.name in motion.q else 0.0
            D[j.child, ti] = parent @ _joint_motion(j, float(q))
    return D


def _project(K: np.ndarray, p_C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = p_C[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * p_C[..., 0] / z + K[0, 1] * p_C[..., 1] / z + K[0, 2]
        v = K[1, 1] * p_C[..., 1] / z + K[1, 2]
    return np.stack([u, v], axis=-1), z


def generate(
    scene: SyntheticScene,
    motion: SyntheticMotion,
    camera: SyntheticCamera,
    rng: np.random.Generator,
    *,
    noise_px: float = 0.5,
    depth_noise_m: float = 0.0,
    bad_fraction: float = 0.0,
    lost_fraction: float = 0.0,
    with_xyz: bool = True,
    color_noise: int = 10,
    with_first_image: bool = False,
) -> SyntheticSequence:
    """Generates feature tracks of ``scene`` moving by ``motion`` seen by ``camera``.

    Args:
        scene: bodies and joints.
        motion: the joint trajectories (T frames).
        camera: the pinhole camera (static).
        rng: the random generator (the result is a pure function of its state).
        noise_px: standard deviation of the Gaussian pixel noise on ``uv``, pixels (>= 0).
        depth_noise_m: standard deviation of the Gaussian noise on depth, metres (>= 0);
            ``xyz`` is the back-projection of the noisy ``uv`` at the noisy depth.
        bad_fraction: share of features made bad (jump, drift or swap), in [0, 1].
        lost_fraction: share of features that end early, in [0, 1].
        with_xyz: if True the tracks carry camera-frame ``xyz`` (an RGB-D camera).
        with_first_image: if True the tracks carry a ``first_image``: each
            body's convex hull (of its features' first-frame projections)
            filled with its colour, far bodies first, on a black background.
        color_noise: per-feature colour variation around the body colour (0..255).

    Returns:
        The tracks and their ground truth (see ``SyntheticSequence``).

    Raises:
        ValueError: for out-of-range noise levels or fractions, or a motion
            that does not fit the scene.
    """
    for name, value in (("noise_px", noise_px), ("depth_noise_m", depth_noise_m)):
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"{name}: expected a finite value >= 0, got {value}")
    for name, value in (("bad_fraction", bad_fraction), ("lost_fraction", lost_fraction)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name}: expected a fraction in [0, 1], got {value}")
    if not 0 <= color_noise <= 255:
        raise ValueError(f"color_noise: expected 0..255, got {color_noise}")
    D = body_motions(scene, motion)
    T = motion.num_frames
    X_CW = np.linalg.inv(camera.X_WC)
    K = camera.K

    source = np.concatenate(
        [np.full(len(b.points_W), i, dtype=np.int64) for i, b in enumerate(scene.bodies)]
    )
    p0 = np.concatenate([b.points_W for b in scene.bodies], axis=0)
    # True world trajectories (N, T, 3).
    p_W = np.einsum("ntij,nj->nti", D[source][..., :3, :3], p0) + D[source][..., :3, 3]
    p_C = p_W @ X_CW[:3, :3].T + X_CW[:3, 3]
    uv_true, z_true = _project(K, p_C)

    # Keep features visible in the first frame.
    w, h = int(camera.width), int(camera.height)

    def in_view(uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        return (
            (z > 1e-6)
            & (uv[..., 0] >= 0)
            & (uv[..., 0] <= w - 1)
            & (uv[..., 1] >= 0)
            & (uv[..., 1] <= h - 1)
        )

    keep = in_view(uv_true[:, 0], z_true[:, 0])
    source, p_C, uv_true = source[keep], p_C[keep], uv_true[keep]
    n = source.shape[0]
    base_colors = np.array([b.color for b in scene.bodies], dtype=np.int64)
    colors = base_colors[source] + rng.integers(-color_noise, color_noise + 1, size=(n, 3))
    colors = np.clip(colors, 0, 255).astype(np.uint8)

    # Bad features.
    points_obs = p_C.copy()
    uv_obs = uv_true.copy()
    bad_kind = np.zeros(n, dtype=np.int64)
    num_bad = int(round(bad_fraction * n))
    if num_bad > 0 and T > 1:
        chosen = rng.permutation(n)[:num_bad]
        kinds = rng.integers(1, 4, size=num_bad)
        swap_rows = list(chosen[kinds == 3])
        if len(swap_rows) % 2 == 1:  # A lone swap becomes a jump.
            kinds[np.flatnonzero(kinds == 3)[-1]] = 1
            swap_rows = swap_rows[:-1]
        for row, kind in zip(chosen, kinds, strict=True):
            bad_kind[row] = kind
            start = int(rng.integers(1, T))
            if kind == 1:  # Jump to a point of another body (or any other point).
                others = np.flatnonzero(source != source[row])
                if others.size == 0:
                    others = np.flatnonzero(np.arange(n) != row)
                if others.size == 0:
                    continue
                target = int(rng.choice(others))
                points_obs[row, start:] = p_C[target, start:]
                uv_obs[row, start:] = uv_true[target, start:]
            elif kind == 2:  # Drift at 0.5..2 px per frame.
                rate = rng.uniform(0.5, 2.0)
                ang = rng.uniform(0.0, 2.0 * np.pi)
                steps = np.arange(T - start, dtype=float)[:, None] + 1.0
                uv_obs[row, start:] += steps * rate * np.array([np.cos(ang), np.sin(ang)])
        for a, b in zip(swap_rows[0::2], swap_rows[1::2], strict=True):
            start = int(rng.integers(1, T))
            pa, pb = points_obs[a, start:].copy(), points_obs[b, start:].copy()
            ua, ub = uv_obs[a, start:].copy(), uv_obs[b, start:].copy()
            points_obs[a, start:], points_obs[b, start:] = pb, pa
            uv_obs[a, start:], uv_obs[b, start:] = ub, ua

    # Noise.
    uv_noisy = uv_obs + rng.normal(0.0, noise_px, size=uv_obs.shape) if noise_px > 0 else uv_obs
    z_obs = points_obs[..., 2]
    valid = in_view(uv_noisy, z_obs)
    # A feature lost once stays lost.
    valid = np.cumprod(valid, axis=1).astype(bool)
    lost = np.zeros(n, dtype=bool)
    num_lost = int(round(lost_fraction * n))
    if num_lost > 0 and T > 1:
        rows = rng.permutation(n)[:num_lost]
        ends = rng.integers(1, T, size=num_lost)
        for row, end in zip(rows, ends, strict=True):
            valid[row, end:] = False
            lost[row] = True
    uv_out = np.where(valid[..., None], uv_noisy, np.nan)
    colors_t = np.where(valid[..., None], colors[:, None, :], 0).astype(np.uint8)

    xyz = None
    if with_xyz:
        z_noisy = z_obs + (
            rng.normal(0.0, depth_noise_m, size=z_obs.shape) if depth_noise_m > 0 else 0.0
        )
        x = (uv_noisy[..., 0] - K[0, 2] - K[0, 1] * (uv_noisy[..., 1] - K[1, 2]) / K[1, 1]) / K[
            0, 0
        ]
        y = (uv_noisy[..., 1] - K[1, 2]) / K[1, 1]
        xyz = np.stack([x * z_noisy, y * z_noisy, z_noisy], axis=-1)
        xyz = np.where(valid[..., None], xyz, np.nan)

    labels = np.where(bad_kind == 0, source, -1).astype(np.int64)
    tracks = FeatureTracks(
        ids=np.arange(n, dtype=np.int64),
        uv=uv_out,
        valid=valid,
        colors=colors_t,
        t=motion.t,
        K=K,
        image_size=(w, h),
        xyz=xyz,
        first_image=_first_image(source, uv_true[:, 0], p_C[:, 0, 2], base_colors, w, h)
        if with_first_image
        else None,
        X_WC=camera.X_WC,
    )

    X_CB = np.einsum("ij,btjk->btik", X_CW, D)
    R_CW = X_CW[:3, :3]
    joints = []
    for j in scene.joints:
        kind = "disconnected" if j.type == "free" else j.type
        axis = R_CW @ j.axis_W if kind in ("revolute", "prismatic") else np.full(3, np.nan)
        point = X_CW[:3, :3] @ j.point_W + X_CW[:3, 3] if kind == "revolute" else np.full(3, np.nan)
        q = motion.q.get(j.name, np.zeros(T))
        joints.append(
            SyntheticJointTruth(
                name=j.name,
                type=kind,
                parent=j.parent,
                child=j.child,
                axis_C=as_frozen_array("axis_C", axis),
                point_C=as_frozen_array("point_C", point),
                q=as_frozen_array("q", q),
            )
        )
    return SyntheticSequence(
        tracks=tracks,
        labels=as_frozen_array("labels", labels, dtype=np.int64),
        source_body=as_frozen_array("source_body", source, dtype=np.int64),
        bad_kind=as_frozen_array("bad_kind", bad_kind, dtype=np.int64),
        lost=as_frozen_array("lost", lost, dtype=bool),
        points_C=as_frozen_array("points_C", points_obs),
        body_poses_C=as_frozen_array("body_poses_C", X_CB),
        body_names=tuple(b.name for b in scene.bodies),
        static=as_frozen_array("static", [b.static for b in scene.bodies], dtype=bool),
        joints=tuple(joints),
        scene=scene,
        camera=camera,
    )


def _first_image(source, uv0, z0, colors, width, height) -> np.ndarray:
    """Each body's convex hull filled with its colour, far bodies first."""
    image = np.zeros((height, width, 3), np.uint8)
    bodies = [b for b in np.unique(source) if (source == b).sum() >= 3]
    bodies.sort(key=lambda b: -float(np.mean(z0[source == b])))
    for b in bodies:
        pts = np.rint(uv0[source == b]).astype(np.int32)
        hull = cv2.convexHull(pts)
        cv2.fillConvexPoly(image, hull, tuple(int(c) for c in colors[b]))
    return image


# --------------------------------------------------------------------------- motions


def random_motion(
    scene: SyntheticScene,
    rng: np.random.Generator,
    *,
    num_frames: int = 60,
    fps: float = 30.0,
    revolute_amplitude: tuple[float, float] = (0.3, 0.7),
    prismatic_amplitude: tuple[float, float] = (0.03, 0.08),
    free_translation: tuple[float, float] = (0.02, 0.06),
    free_rotation: tuple[float, float] = (0.1, 0.4),
) -> SyntheticMotion:
    """Random smooth joint trajectories that start at 0 and move every joint.

    Each 1-dof joint follows ``q(s) = a (sin(2 pi f s + phi) - sin(phi))`` for
    ``s`` in [0, 1], with ``a`` uniform in the amplitude range (random sign),
    ``f`` in [0.4, 1.0] and ``phi`` in [0, 2 pi). A free joint moves in the
    plane of the table when ``scene.planar`` (rotation about the scene z axis
    through its body's centroid, translation in x-y), in 3-D otherwise: the
    angle ramps linearly, the translation follows a curved path (a smoothstep
    ``3s^2 - 2s^3`` along a random direction plus half a sine arc sideways), so
    the motion is neither a rotation about a fixed point nor a translation.

    Args:
        scene: the scene.
        rng: the random generator.
        num_frames: T (>= 2).
        fps: frame rate, Hz (> 0).
        revolute_amplitude: (min, max) radians.
        prismatic_amplitude: (min, max) metres.
        free_translation: (min, max) metres, the final translation of free bodies.
        free_rotation: (min, max) radians, the final rotation of free bodies.
    """
    if num_frames < 2:
        raise ValueError(f"num_frames: expected >= 2, got {num_frames}")
    if fps <= 0:
        raise ValueError(f"fps: expected > 0, got {fps}")
    s = np.linspace(0.0, 1.0, num_frames)
    q: dict[str, np.ndarray] = {}
    poses: dict[str, np.ndarray] = {}
    for j in scene.joints:
        if j.type in ("revolute", "prismatic"):
            lo, hi = revolute_amplitude if j.type == "revolute" else prismatic_amplitude
            a = rng.uniform(lo, hi) * rng.choice([-1.0, 1.0])
            f = rng.uniform(0.4, 1.0)
            phi = rng.uniform(0.0, 2.0 * np.pi)
            traj = np.sin(2 * np.pi * f * s + phi) - np.sin(phi)
            q[j.name] = a * traj / max(np.abs(traj).max(), 1e-9)
        elif j.type == "free":
            centre = scene.bodies[j.child].points_W.mean(axis=0)
            if scene.planar:
                axis = np.array([0.0, 0.0, 1.0])
                d = np.append(rng.normal(size=2), 0.0)
            else:
                axis = rng.normal(size=3)
                d = rng.normal(size=3)
            d = d / np.linalg.norm(d) * rng.uniform(*free_translation)
            ang = rng.uniform(*free_rotation) * rng.choice([-1.0, 1.0])
            P = np.empty((num_frames, 4, 4))
            # Rotation and translation follow different profiles, so that the motion is
            # not a rotation about one fixed point (a constant twist would look revolute).
            side = np.cross(axis / np.linalg.norm(axis), d)
            for ti, si in enumerate(s):
                R = rotation_about_axis(axis, ang * si)
                path = (3 * si**2 - 2 * si**3) * d + 0.5 * np.sin(np.pi * si) * side
                P[ti] = _transform(R, centre - R @ centre + path)
            poses[j.name] = P
    return SyntheticMotion(t=np.arange(num_frames) / fps, q=q, poses=poses)


# --------------------------------------------------------------------------- scene factories

_PALETTE = (
    (200, 40, 40),
    (40, 160, 40),
    (40, 60, 200),
    (200, 170, 30),
    (160, 40, 160),
    (30, 170, 170),
    (230, 120, 30),
    (100, 100, 100),
    (90, 50, 20),
    (240, 240, 240),
)


def _color(i: int) -> tuple[int, int, int]:
    return _PALETTE[i % len(_PALETTE)]


def _background(rng: np.random.Generator, num: int, center, size=(0.7, 0.5)) -> SyntheticBody:
    pts = plane_points(size, num, rng) + np.asarray(center, dtype=float)
    return SyntheticBody(name="background", points_W=pts, static=True, color=(150, 120, 80))


def scissors_scene(
    rng: np.random.Generator,
    *,
    center_W: tuple[float, float, float] = (0.6, 0.0, 0.0),
    yaw: float | None = None,
    link_length: float = 0.2,
    link_width: float = 0.03,
    opening: float | None = None,
    features_per_link: int = 120,
    pivot_features: int = 4,
    moving_base: bool = True,
    background_features: int = 0,
) -> SyntheticScene:
    """A planar two-link object with one revolute joint (scissors, pliers, shears).

    Two thin plates lying on the table (top surface 1 cm above it) cross at a
    pivot at ``center_W``; the joint axis is the scene z axis through the pivot.
    The first link moves freely in the plane when ``moving_base`` (a "free"
    joint to the world), so the whole object may be pushed around.

    Args:
        rng: the random generator (point sampling and a random yaw).
        center_W: the pivot on the table, metres.
        yaw: orientation of the first link about z, radians (random if None).
        link_length, link_width: plate size, metres.
        opening: initial angle between the links, radians (random in
            [0.4, 1.0] if None).
        features_per_link: points sampled on each plate.
        pivot_features: points placed within 2 mm of the pivot on the second
            link (the visible screw of a pair of scissors).
        moving_base: give the first link a free planar motion.
        background_features: points on a static table-top background (0 = none).
    """
    c = np.asarray(center_W, dtype=float)
    yaw = float(rng.uniform(-np.pi, np.pi)) if yaw is None else float(yaw)
    opening = float(rng.uniform(0.4, 1.0)) if opening is None else float(opening)
    bodies = []
    for i, ang in enumerate((yaw, yaw + opening)):
        pts = plane_points((link_length, link_width), features_per_link, rng)
        pts[:, 0] += link_length * 0.25  # Pivot a quarter of the way along the link.
        if i == 1:
            r = rng.uniform(0.0, 0.002, size=pivot_features)
            a = rng.uniform(0.0, 2 * np.pi, size=pivot_features)
            pivot = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(pivot_features)])
            pts = np.vstack([pts, pivot])
        R = rotation_about_axis(np.array([0.0, 0.0, 1.0]), ang)
        pts = pts @ R.T + c + np.array([0.0, 0.0, 0.01 + 0.002 * i])
        bodies.append(SyntheticBody(name=f"link{i}", points_W=pts, color=_color(i)))
    joints = [
        SyntheticJoint(name="pivot", type="revolute", parent=0, child=1, point_W=c + [0, 0, 0.01])
    ]
    if moving_base:
        joints.append(SyntheticJoint(name="base", type="free", parent=-1, child=0))
    if background_features > 0:
        bodies.append(_background(rng, background_features, c))
    return SyntheticScene(bodies=tuple(bodies), joints=tuple(joints), planar=True)


def prismatic_pair_scene(
    rng: np.random.Generator,
    *,
    center_W: tuple[float, float, float] = (0.6, 0.0, 0.0),
    yaw: float | None = None,
    features_per_link: int = 120,
    moving_base: bool = True,
    background_features: int = 0,
) -> SyntheticScene:
    """A planar pair of plates that slide against each other (a ruler in a sleeve).

    Args:
        rng: the random generator.
        center_W: centre of the pair on the table, metres.
        yaw: direction of the slide about z, radians (random if None).
        features_per_link: points sampled on each plate.
        moving_base: give the first plate a free planar motion.
        background_features: points on a static background (0 = none).
    """
    c = np.asarray(center_W, dtype=float)
    yaw = float(rng.uniform(-np.pi, np.pi)) if yaw is None else float(yaw)
    R = rotation_about_axis(np.array([0.0, 0.0, 1.0]), yaw)
    a = plane_points((0.16, 0.05), features_per_link, rng) + [-0.06, 0.0, 0.01]
    b = plane_points((0.16, 0.03), features_per_link, rng) + [0.08, 0.0, 0.012]
    bodies = [
        SyntheticBody(name="sleeve", points_W=a @ R.T + c, color=_color(0)),
        SyntheticBody(name="slider", points_W=b @ R.T + c, color=_color(1)),
    ]
    joints = [SyntheticJoint(name="slide", type="prismatic", parent=0, child=1, axis_W=R[:, 0])]
    if moving_base:
        joints.append(SyntheticJoint(name="base", type="free", parent=-1, child=0))
    if background_features > 0:
        bodies.append(_background(rng, background_features, c))
    return SyntheticScene(bodies=tuple(bodies), joints=tuple(joints), planar=True)


def planar_chain_scene(
    spec: str,
    rng: np.random.Generator,
    *,
    center_W: tuple[float, float, float] = (0.6, 0.0, 0.0),
    link_length: float = 0.08,
    link_width: float = 0.025,
    features_per_link: int = 60,
    pivot_features: int = 3,
    bend: tuple[float, float] = (0.5, 1.0),
    yaw: float | None = None,
    moving_base: bool = True,
    background_features: int = 0,
) -> SyntheticScene:
    """A planar serial chain from a spec string such as "PRPRPRP" (thesis ch. 11).

    Link 0 is the base; joint k (the k-th letter, "R" revolute about the scene
    z axis or "P" prismatic along the parent link) connects link k to link k+1.
    Links are plates of ``link_length`` x ``link_width`` lying on the table.
    A revolute link starts at the end of its parent, turned by a random bend
    of ``bend`` radians (random sign): a chain lying bent, as a toy does, not
    a straight bar (straight links turning out of the straight pose change
    their features' distances only to second order, so a small rotation
    would be invisible). ``pivot_features`` points within 2 mm of each pivot
    lie on the child. A prismatic link continues along its parent, offset
    sideways by half a width so that it can slide past it. The chain is
    centred on ``center_W``.

    Args:
        spec: the joints, a string over {"R", "P"} (at least one letter).
        rng: the random generator.
        center_W: where the chain's centroid lies on the table, metres.
        link_length, link_width: plate size, metres.
        features_per_link: points per link.
        pivot_features: points near each revolute pivot, on the child link.
        bend: (min, max) magnitude of the initial angle at each revolute joint, radians.
        yaw: direction of the base link about z, radians (random if None).
        moving_base: give the base link a free planar motion (it is pushed too).
        background_features: points on a static background (0 = none).

    Raises:
        ValueError: for an empty spec or letters other than R and P.
    """
    if not spec or set(spec.upper()) - {"R", "P"}:
        raise ValueError(f"spec: expected a non-empty string of 'R' and 'P', got {spec!r}")
    if not 0 <= bend[0] <= bend[1]:
        raise ValueError(f"bend: expected 0 <= min <= max radians, got {bend}")
    spec = spec.upper()
    c = np.asarray(center_W, dtype=float)
    ang = float(rng.uniform(-np.pi, np.pi)) if yaw is None else float(yaw)
    start = np.zeros(2)
    link_points, pivots, axes = [], [], []
    for i in range(len(spec) + 1):
        kind = None if i == 0 else spec[i - 1]
        if kind == "R":
            ang += rng.uniform(*bend) * rng.choice([-1.0, 1.0])
        direction = np.array([np.cos(ang), np.sin(ang)])
        normal = np.array([-direction[1], direction[0]])
        if kind == "P":
            start = start + 0.5 * link_width * normal * (1 if i % 2 else -1)
        local = plane_points((link_length, link_width), features_per_link, rng)[:, :2]
        local[:, 0] += link_length / 2
        pts = start + local[:, 0:1] * direction + local[:, 1:2] * normal
        if kind == "R":
            r = rng.uniform(0.0, 0.002, size=pivot_features)
            a = rng.uniform(0.0, 2 * np.pi, size=pivot_features)
            pts = np.vstack([pts, start + np.column_stack([r * np.cos(a), r * np.sin(a)])])
        link_points.append(pts)
        pivots.append(start.copy())
        axes.append(direction.copy())
        start = start + link_length * direction
    shift = c[:2] - np.concatenate(link_points).mean(axis=0)
    bodies, joints = [], []
    for i, pts in enumerate(link_points):
        z = np.full((len(pts), 1), 0.01 + 0.001 * i)
        bodies.append(
            SyntheticBody(name=f"link{i}", points_W=np.hstack([pts + shift, z]), color=_color(i))
        )
        if i > 0:
            kind = "revolute" if spec[i - 1] == "R" else "prismatic"
            parent_axis = np.append(axes[i - 1], 0.0)
            joints.append(
                SyntheticJoint(
                    name=f"joint{i - 1}",
                    type=kind,
                    parent=i - 1,
                    child=i,
                    axis_W=np.array([0.0, 0.0, 1.0]) if kind == "revolute" else parent_axis,
                    point_W=np.append(pivots[i] + shift, 0.01),
                )
            )
    if moving_base:
        joints.append(SyntheticJoint(name="base", type="free", parent=-1, child=0))
    if background_features > 0:
        bodies.append(_background(rng, background_features, c))
    return SyntheticScene(bodies=tuple(bodies), joints=tuple(joints), planar=True)


def _box_body(name, size, X_WB, num, rng, color, static=False) -> SyntheticBody:
    return SyntheticBody(
        name=name, points_W=_place(box_points(size, num, rng), X_WB), static=static, color=color
    )


def door_scene(
    rng: np.random.Generator,
    *,
    features_per_body: int = 150,
) -> SyntheticScene:
    """A 3-D cabinet door: a static frame (background) and a door on a vertical hinge.

    The door (0.3 x 0.02 x 0.4 m) stands on the table at x = 0.6 m, facing the
    default camera (-y), hinged about the scene z axis at its left edge.
    """
    frame = _box_body(
        "frame",
        (0.36, 0.3, 0.44),
        _transform(None, [0.6, 0.17, 0.22]),
        features_per_body,
        rng,
        _color(7),
        static=True,
    )
    door = _box_body(
        "door",
        (0.3, 0.02, 0.4),
        _transform(None, [0.6, 0.0, 0.22]),
        features_per_body,
        rng,
        _color(0),
    )
    hinge = SyntheticJoint(
        name="hinge",
        type="revolute",
        parent=0,
        child=1,
        axis_W=[0, 0, 1],
        point_W=[0.45, 0.0, 0.22],
    )
    return SyntheticScene(bodies=(frame, door), joints=(hinge,))


def drawer_scene(
    rng: np.random.Generator,
    *,
    features_per_body: int = 150,
) -> SyntheticScene:
    """A 3-D drawer: a static cabinet (background) and a drawer front sliding along -y."""
    cabinet = _box_body(
        "cabinet",
        (0.4, 0.3, 0.3),
        _transform(None, [0.6, 0.16, 0.15]),
        features_per_body,
        rng,
        _color(7),
        static=True,
    )
    drawer = _box_body(
        "drawer",
        (0.34, 0.04, 0.12),
        _transform(None, [0.6, 0.0, 0.15]),
        features_per_body,
        rng,
        _color(1),
    )
    slide = SyntheticJoint(name="slide", type="prismatic", parent=0, child=1, axis_W=[0, -1, 0])
    return SyntheticScene(bodies=(cabinet, drawer), joints=(slide,))


def laptop_scene(
    rng: np.random.Generator,
    *,
    features_per_body: int = 150,
    background_features: int = 150,
) -> SyntheticScene:
    """A 3-D laptop: a keyboard base lying on the table and a screen on a horizontal hinge.

    The hinge runs along scene x at the back edge of the base; body 0 is a
    static table-top background (when ``background_features`` > 0).
    """
    bodies = []
    if background_features > 0:
        bodies.append(_background(rng, background_features, (0.6, 0.0, 0.0), size=(0.8, 0.6)))
    base_index = len(bodies)
    bodies.append(
        _box_body(
            "keyboard",
            (0.3, 0.2, 0.02),
            _transform(None, [0.6, 0.0, 0.01]),
            features_per_body,
            rng,
            _color(2),
        )
    )
    # Screen open at 100 degrees from the base: tilted back from vertical by 10 degrees.
    R = rotation_about_axis(np.array([1.0, 0.0, 0.0]), np.radians(-10.0))
    X = _transform(R, [0.6, 0.1, 0.02]) @ _transform(None, [0.0, 0.0, 0.1])
    bodies.append(_box_body("screen", (0.3, 0.01, 0.2), X, features_per_body, rng, _color(3)))
    hinge = SyntheticJoint(
        name="hinge",
        type="revolute",
        parent=base_index,
        child=base_index + 1,
        axis_W=[1, 0, 0],
        point_W=[0.6, 0.1, 0.02],
    )
    return SyntheticScene(bodies=tuple(bodies), joints=(hinge,))


# --------------------------------------------------------------------------- evaluation


@dataclass(frozen=True, kw_only=True)
class StructureMatch:
    """How a perceived planar structure compares with the ground truth.

    Fields:
        body_map: perceived body id -> true body index (majority of its good features).
        bodies_found: true bodies that some perceived body maps to.
        bodies_expected: true bodies that had enough features tracked through
            the whole sequence to be found, with every static body counted
            once (static bodies do not move relative to each other).
        joints_expected: the true revolute/prismatic joints between expected bodies.
        joints_right: true joints found between the right bodies with the right
            type and, for revolute joints, the joint point within
            ``point_tolerance_px`` of the truth, for prismatic joints the axis
            within ``axis_tolerance_deg``.
        extra_joints: perceived revolute/prismatic joints that match no true joint.
        structure_ok: every expected body found exactly once, and the joint
            types between them exactly the true ones.
        point_errors_px: revolute joint point errors, pixels, of the right-typed joints.
        axis_errors_deg: prismatic axis errors, degrees, of the right-typed joints.
    """

    body_map: dict
    bodies_found: int
    bodies_expected: int
    joints_expected: int
    joints_right: int
    extra_joints: int
    structure_ok: bool
    point_errors_px: tuple
    axis_errors_deg: tuple


def match_planar_structure(
    seq: SyntheticSequence,
    segmentation,
    model,
    *,
    min_features: int = 4,
    point_tolerance_px: float = 10.0,
    axis_tolerance_deg: float = 10.0,
) -> StructureMatch:
    """Compares a perceived image-plane model with the ground truth of ``seq``.

    Args:
        seq: the synthetic sequence the tracks came from.
        segmentation: the ``Segmentation`` (feature ids as in ``seq.tracks``).
        model: the ``KinematicModel`` in image-plane coordinates (u, v, 0).
        min_features: a true body needs this many good features tracked in
            every frame to be expected.
        point_tolerance_px, axis_tolerance_deg: tolerances of a right joint.
    """
    tracks = seq.tracks
    full = tracks.valid.all(axis=1)
    truth = seq.labels.copy()
    static = np.flatnonzero(seq.static)
    canon = np.arange(seq.num_bodies)
    # Unmoved bodies (static, or never a joint's child) are one rigid body.
    moving_child = {j.child for j in seq.scene.joints}
    unmoved = [b for b in range(seq.num_bodies) if b not in moving_child]
    if len(unmoved) > 1:
        canon[unmoved] = min(unmoved)
    truth = np.where(truth >= 0, canon[np.maximum(truth, 0)], -1)
    counts = np.bincount(truth[full & (truth >= 0)], minlength=seq.num_bodies)
    expected = {b for b in range(seq.num_bodies) if counts[b] >= min_features}
    del static
    row_of = {int(i): r for r, i in enumerate(tracks.ids)}
    body_map: dict[int, int] = {}
    for b in range(segmentation.num_bodies):
        rows = [row_of[int(i)] for i in segmentation.feature_ids[segmentation.labels == b]]
        lab = truth[rows]
        lab = lab[lab >= 0]
        if lab.size:
            body_map[b] = int(np.bincount(lab).argmax())
    mapped = list(body_map.values())
    found = set(mapped) & expected
    unique = len(mapped) == len(set(mapped))

    def key(a, b):
        return (min(a, b), max(a, b))

    K = seq.camera.K
    true_joints = {}
    for j in seq.joints:
        if j.type not in ("revolute", "prismatic"):
            continue
        a, b = canon[j.parent] if j.parent >= 0 else -1, canon[j.child]
        if a in expected and b in expected:
            true_joints[key(a, b)] = j
    right = 0
    extra = 0
    perceived = {}
    point_err, axis_err = [], []
    for j in model.joints:
        if j.type not in ("revolute", "prismatic"):
            continue
        if j.parent not in body_map or j.child not in body_map:
            extra += 1
            continue
        k = key(body_map[j.parent], body_map[j.child])
        perceived[k] = j.type
        t = true_joints.get(k)
        if t is None or t.type != j.type:
            extra += t is None
            continue
        if j.type == "revolute":
            p = K @ t.point_C
            err = float(np.linalg.norm(p[:2] / p[2] - j.point[:2]))
            point_err.append(err)
            right += err <= point_tolerance_px
        else:
            # The true axis as an image direction at the child's first-frame centroid.
            rows = seq.labels == t.child
            c = seq.points_C[rows, 0].mean(axis=0)
            p0, p1 = K @ c, K @ (c + 0.01 * t.axis_C)
            d = p1[:2] / p1[2] - p0[:2] / p0[2]
            d = d / np.linalg.norm(d)
            cosang = abs(float(d @ j.axis[:2]) / np.linalg.norm(j.axis[:2]))
            err = float(np.degrees(np.arccos(np.clip(cosang, 0.0, 1.0))))
            axis_err.append(err)
            right += err <= axis_tolerance_deg
    ok = (
        unique
        and found == expected
        and set(mapped) <= expected
        and perceived == {k: v.type for k, v in true_joints.items()}
    )
    return StructureMatch(
        body_map=body_map,
        bodies_found=len(found),
        bodies_expected=len(expected),
        joints_expected=len(true_joints),
        joints_right=right,
        extra_joints=extra,
        structure_ok=bool(ok),
        point_errors_px=tuple(point_err),
        axis_errors_deg=tuple(axis_err),
    )
