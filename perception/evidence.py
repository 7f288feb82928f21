"""The evidence types that flow between the perception factors and the planners.

Every type is a small frozen dataclass of numpy arrays. Arrays are copied on
construction and made read-only, so a value placed on an abstract-valued port
can never be changed by whoever reads it. Each type checks itself when it is
built (shapes, dtypes, finite values) and raises a ``ValueError`` that names the
field, the value it got and what was expected.

Frames and units:

* image positions ``uv`` are pixels, ``u`` to the right and ``v`` down;
* 3-D points from perception are metres in the camera frame ``C`` of the first
  frame of the interaction unless a type says otherwise (``frame`` fields);
* rigid transforms are 4x4 homogeneous matrices; ``X_AB`` maps coordinates in
  frame ``B`` to coordinates in frame ``A`` (Drake's monogram notation).

"Too little evidence" is never an exception here: types that a diagram emits
carry an ``ok`` flag and a ``message`` saying what is missing.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "JOINT_TYPES",
    "BodyMotion",
    "BodyMotions",
    "CameraView",
    "DiscoveredBody",
    "DiscoveredJoint",
    "FeatureTracks",
    "KinematicModel",
    "PushCommand",
    "PushOutcome",
    "Segmentation",
    "as_frozen_array",
]

#: The joint types perception can report, in the order of the confidence vectors.
JOINT_TYPES = ("rigid", "prismatic", "revolute", "disconnected")


def as_frozen_array(
    name: str,
    value: Any,
    *,
    dtype: Any = np.float64,
    shape: tuple[int | None, ...] | None = None,
    finite: bool = False,
    allow_nan: bool = True,
) -> np.ndarray:
    """Returns a read-only copy of ``value`` as an array, checked.

    Args:
        name: the argument's name, used in error messages.
        value: anything ``numpy.asarray`` accepts.
        dtype: the dtype to convert to.
        shape: the expected shape; ``None`` entries match any size.
        finite: if True every element must be finite (no NaN, no inf).
        allow_nan: if False, NaN is refused, but (unlike ``finite``) inf is too.

    Raises:
        ValueError: if the value cannot be converted or has the wrong shape, or
            holds non-finite values where they are not allowed.
    """
    try:
        array = np.array(value, dtype=dtype, copy=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: cannot convert to an array of {np.dtype(dtype)}: {e}") from e
    if shape is not None:
        ok = array.ndim == len(shape) and all(
            want is None or want == got for want, got in zip(shape, array.shape, strict=False)
        )
        if not ok:
            want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name}: expected shape {want}, got {array.shape}")
    if np.issubdtype(array.dtype, np.floating):
        if finite and not np.all(np.isfinite(array)):
            raise ValueError(f"{name}: expected finite values, got NaN or infinity")
        if not allow_nan and not np.all(np.isfinite(array)):
            raise ValueError(f"{name}: expected no NaN or infinity")
        if np.any(np.isinf(array)):
            raise ValueError(f"{name}: infinite values are not allowed (use NaN for missing)")
    array.setflags(write=False)
    return array


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _check_rigid_transforms(name: str, X: np.ndarray) -> None:
    """Checks that every finite 4x4 in ``X`` (..., 4, 4) is a rigid transform."""
    flat = X.reshape(-1, 4, 4)
    good = np.all(np.isfinite(flat), axis=(1, 2))
    if not np.any(good):
        return
    R = flat[good, :3, :3]
    err = np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)).max()
    if err > 1e-6:
        raise ValueError(f"{name}: rotation parts must be orthonormal (error {err:.2e})")
    bottom = flat[good, 3, :]
    if np.abs(bottom - np.array([0.0, 0.0, 0.0, 1.0])).max() > 1e-9:
        raise ValueError(f"{name}: the last row of each transform must be [0, 0, 0, 1]")


@dataclass(frozen=True, kw_only=True)
class FeatureTracks:
    """Point features tracked through one interaction.

    Fields:
        ids: (N,) int64 unique feature ids; an id is never reused.
        uv: (N, T, 2) pixel positions; NaN where the feature is not valid.
        valid: (N, T) bool; True where the feature was tracked in that frame.
        colors: (N, T, 3) uint8 RGB color of the feature in each frame (0 where invalid).
        t: (T,) strictly increasing timestamps, seconds.
        K: (3, 3) pinhole intrinsics of the camera.
        image_size: (width, height) in pixels.
        xyz: optional (N, T, 3) metres in the camera frame of each frame (from
            depth), NaN where unknown.
        first_image: optional (height, width, 3) uint8 RGB image of the first frame.
        X_WC: optional (4, 4) pose of the camera in the world (a static camera).
        arm_distance_px: optional (N,) float: the feature's least distance in pixels to
            the robot arm seen in the image (the tracker's mask) over the frames where it
            was valid; ``inf`` where the arm never showed. None when no arm mask was
            given. A feature beside the arm can be dragged along the arm's edge by the
            LK window as the arm moves (:func:`perception.segmentation.segment_rigid_bodies`
            drops a body made only of such features).
    """

    ids: np.ndarray
    uv: np.ndarray
    valid: np.ndarray
    colors: np.ndarray
    t: np.ndarray
    K: np.ndarray
    image_size: tuple[int, int]
    xyz: np.ndarray | None = None
    first_image: np.ndarray | None = None
    X_WC: np.ndarray | None = None
    arm_distance_px: np.ndarray | None = None

    def __post_init__(self):
        ids = as_frozen_array("ids", self.ids, dtype=np.int64, shape=(None,))
        n = ids.shape[0]
        if len(np.unique(ids)) != n:
            raise ValueError("ids: feature ids must be unique")
        uv = as_frozen_array("uv", self.uv, shape=(n, None, 2))
        num_t = uv.shape[1]
        valid = as_frozen_array("valid", self.valid, dtype=bool, shape=(n, num_t))
        if np.any(valid & ~np.all(np.isfinite(uv), axis=2)):
            raise ValueError("uv: positions must be finite wherever valid is True")
        colors = np.asarray(self.colors)
        if colors.ndim == 2:  # (N, 3): one color per feature, repeated over frames.
            colors = np.repeat(colors[:, None, :], num_t, axis=1)
        colors = as_frozen_array("colors", colors, dtype=np.uint8, shape=(n, num_t, 3))
        t = as_frozen_array("t", self.t, shape=(num_t,), finite=True)
        if num_t > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("t: timestamps must be strictly increasing")
        K = as_frozen_array("K", self.K, shape=(3, 3), finite=True)
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        try:
            width, height = (int(v) for v in self.image_size)
        except (TypeError, ValueError) as e:
            raise ValueError(
                f"image_size: expected (width, height), got {self.image_size!r}"
            ) from e
        if width <= 0 or height <= 0:
            raise ValueError(f"image_size: expected positive sizes, got {(width, height)}")
        _set(self, "ids", ids)
        _set(self, "uv", uv)
        _set(self, "valid", valid)
        _set(self, "colors", colors)
        _set(self, "t", t)
        _set(self, "K", K)
        _set(self, "image_size", (width, height))
        if self.xyz is not None:
            _set(self, "xyz", as_frozen_array("xyz", self.xyz, shape=(n, num_t, 3)))
        if self.first_image is not None:
            image = as_frozen_array(
                "first_image", self.first_image, dtype=np.uint8, shape=(height, width, 3)
            )
            _set(self, "first_image", image)
        if self.X_WC is not None:
            X_WC = as_frozen_array("X_WC", self.X_WC, shape=(4, 4), finite=True)
            _check_rigid_transforms("X_WC", X_WC)
            _set(self, "X_WC", X_WC)
        if self.arm_distance_px is not None:
            try:
                dist = np.array(self.arm_distance_px, dtype=np.float64, copy=True)
            except (TypeError, ValueError) as e:
                raise ValueError(f"arm_distance_px: cannot convert to floats: {e}") from e
            if dist.shape != (n,):
                raise ValueError(f"arm_distance_px: expected shape ({n},), got {dist.shape}")
            if np.any(np.isnan(dist)) or np.any(dist < 0):
                raise ValueError("arm_distance_px: expected distances >= 0 (inf: never near)")
            dist.setflags(write=False)
            _set(self, "arm_distance_px", dist)

    @property
    def num_features(self) -> int:
        return int(self.ids.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.uv.shape[1])

    def subset(self, rows: np.ndarray) -> FeatureTracks:
        """Returns the tracks of the features at ``rows`` (indices or a bool mask)."""
        rows = np.asarray(rows)
        return dataclasses.replace(
            self,
            ids=self.ids[rows],
            uv=self.uv[rows],
            valid=self.valid[rows],
            colors=self.colors[rows],
            xyz=None if self.xyz is None else self.xyz[rows],
            arm_distance_px=None if self.arm_distance_px is None else self.arm_distance_px[rows],
        )


@dataclass(frozen=True)
class CameraView:
    """One frame of the camera: what it sees as an interaction ends, for example.

    Fields:
        rgb: (H, W, 3) uint8 color image.
        depth: (H, W) float depth image, m (NaN or <= 0 where unknown).
        mask: optional (H, W) bool, True on the robot arm (no feature is taken there).
    """

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray | None = None

    def check(self, image_size) -> None:
        """Raises ValueError unless the images are ``image_size`` = (width, height), the
        color uint8 RGB and the depth floating point."""
        width, height = (int(v) for v in image_size)
        rgb, depth = np.asarray(self.rgb), np.asarray(self.depth)
        if rgb.shape != (height, width, 3) or rgb.dtype != np.uint8:
            raise ValueError(
                f"final_view.rgb: expected a ({height}, {width}, 3) uint8 image, got shape "
                f"{rgb.shape} dtype {rgb.dtype}"
            )
        if depth.shape != (height, width) or not np.issubdtype(depth.dtype, np.floating):
            raise ValueError(
                f"final_view.depth: expected a ({height}, {width}) float image in m, got "
                f"shape {depth.shape} dtype {depth.dtype}"
            )
        if self.mask is not None and np.shape(self.mask) != (height, width):
            raise ValueError(
                f"final_view.mask: expected shape ({height}, {width}), got {np.shape(self.mask)}"
            )


@dataclass(frozen=True, kw_only=True)
class Segmentation:
    """Features grouped into rigid bodies.

    Fields:
        feature_ids: (N,) int64 ids of the features, as in ``FeatureTracks.ids``.
        labels: (N,) int64 body index per feature, 0..num_bodies-1; -1 = discarded.
        num_bodies: how many bodies were found.
        no_relative_motion: True when the features never moved relative to one
            another: everything is one body, and that is a finding, not a failure.
        ok: False when there was too little evidence to segment at all.
        message: a human-readable status.
    """

    feature_ids: np.ndarray
    labels: np.ndarray
    num_bodies: int
    no_relative_motion: bool = False
    ok: bool = True
    message: str = ""

    def __post_init__(self):
        ids = as_frozen_array("feature_ids", self.feature_ids, dtype=np.int64, shape=(None,))
        labels = as_frozen_array("labels", self.labels, dtype=np.int64, shape=(ids.shape[0],))
        num_bodies = int(self.num_bodies)
        if num_bodies < 0:
            raise ValueError(f"num_bodies: expected >= 0, got {num_bodies}")
        if labels.size and (labels.min() < -1 or labels.max() >= num_bodies):
            raise ValueError(
                f"labels: expected values in [-1, {num_bodies - 1}], "
                f"got [{labels.min()}, {labels.max()}]"
            )
        _set(self, "feature_ids", ids)
        _set(self, "labels", labels)
        _set(self, "num_bodies", num_bodies)

    def members(self, body: int) -> np.ndarray:
        """Row indices of the features labelled ``body``."""
        return np.flatnonzero(self.labels == body)


@dataclass(frozen=True, kw_only=True)
class BodyMotion:
    """The 3-D shape and motion of one rigid body.

    Fields:
        body: the body index (as in ``Segmentation.labels``).
        feature_rows: (M,) int64 rows of this body's features in the tracks.
        points: (M, 3) the features' positions in the camera frame of the first
            frame, metres (or an unknown common scale when ``scale_known`` is False).
        poses: (T, 4, 4) ``X_C0_Ct``-style motion of the body: the transform that
            maps the body's first-frame points to frame t, ``p_t = X[t] @ p_0``;
            NaN where the pose could not be estimated.
        scale_known: True when the points are metric (RGB-D), False for monocular.
        ok: False when the body has too little evidence for shape and motion.
        message: why not, when not ok.
    """

    body: int
    feature_rows: np.ndarray
    points: np.ndarray
    poses: np.ndarray
    scale_known: bool
    ok: bool = True
    message: str = ""

    def __post_init__(self):
        rows = as_frozen_array("feature_rows", self.feature_rows, dtype=np.int64, shape=(None,))
        points = as_frozen_array("points", self.points, shape=(rows.shape[0], 3))
        poses = as_frozen_array("poses", self.poses, shape=(None, 4, 4))
        _check_rigid_transforms("poses", poses)
        _set(self, "body", int(self.body))
        _set(self, "feature_rows", rows)
        _set(self, "points", points)
        _set(self, "poses", poses)

    def trajectory(self) -> np.ndarray:
        """(M, T, 3) the body's points moved by its pose in every frame."""
        R = self.poses[:, :3, :3]
        p = self.poses[:, :3, 3]
        return np.einsum("tij,mj->mti", R, self.points) + p[None, :, :]


@dataclass(frozen=True, kw_only=True)
class BodyMotions:
    """Shape and motion of every body of a segmentation.

    Fields:
        bodies: one ``BodyMotion`` per body, in body-index order.
        t: (T,) timestamps, seconds.
        mode: "rgbd" (metric) or "monocular" (scale per body unknown).
        X_WC: optional (4, 4) pose of the camera in the world.
    """

    bodies: tuple[BodyMotion, ...]
    t: np.ndarray
    mode: str
    X_WC: np.ndarray | None = None

    def __post_init__(self):
        bodies = tuple(self.bodies)
        for i, b in enumerate(bodies):
            if not isinstance(b, BodyMotion):
                raise ValueError(f"bodies[{i}]: expected a BodyMotion, got {type(b).__name__}")
        t = as_frozen_array("t", self.t, shape=(None,), finite=True)
        for i, b in enumerate(bodies):
            if b.poses.shape[0] != t.shape[0]:
                raise ValueError(
                    f"bodies[{i}].poses: expected {t.shape[0]} frames, got {b.poses.shape[0]}"
                )
        if self.mode not in ("rgbd", "monocular"):
            raise ValueError(f"mode: expected 'rgbd' or 'monocular', got {self.mode!r}")
        _set(self, "bodies", bodies)
        _set(self, "t", t)
        if self.X_WC is not None:
            X_WC = as_frozen_array("X_WC", self.X_WC, shape=(4, 4), finite=True)
            _check_rigid_transforms("X_WC", X_WC)
            _set(self, "X_WC", X_WC)


@dataclass(frozen=True, kw_only=True)
class DiscoveredBody:
    """One rigid body of a discovered kinematic model.

    Fields:
        id: the body's id, unique in the model (0..).
        points: (M, 3) points on the body, in the model's frame, metres.
        feature_ids: (M,) int64 ids of the features the points come from (-1 if none).
        static: True when the body did not move (fixed to the world).
    """

    id: int
    points: np.ndarray
    feature_ids: np.ndarray
    static: bool = False

    def __post_init__(self):
        points = as_frozen_array("points", self.points, shape=(None, 3), finite=True)
        ids = as_frozen_array(
            "feature_ids", self.feature_ids, dtype=np.int64, shape=(points.shape[0],)
        )
        _set(self, "id", int(self.id))
        _set(self, "points", points)
        _set(self, "feature_ids", ids)


@dataclass(frozen=True, kw_only=True)
class DiscoveredJoint:
    """The relation perceived between two bodies.

    Fields:
        parent, child: body ids.
        type: one of ``JOINT_TYPES``.
        confidences: (4,) in [0, 1], in ``JOINT_TYPES`` order (rigid, prismatic,
            revolute, disconnected), as merged in thesis section 9.2.4.
        axis: (3,) unit axis direction in the model's frame (NaN for rigid and
            disconnected joints).
        point: (3,) a point on a revolute axis, metres (NaN otherwise).
        q_range: (2,) observed [min, max] of the joint coordinate (radians or
            metres) relative to the first frame.
        q: optional (T,) the joint coordinate in every frame.
        evidence: why the joint has this type when it is more than one interaction's fit
            (e.g. "revolute axes of two pushes 40 deg apart": a free body pushed twice
            turned about different pivots); "" otherwise.
    """

    parent: int
    child: int
    type: str
    confidences: np.ndarray
    axis: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    point: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    q_range: np.ndarray = field(default_factory=lambda: np.zeros(2))
    q: np.ndarray | None = None
    evidence: str = ""

    def __post_init__(self):
        if self.type not in JOINT_TYPES:
            raise ValueError(f"type: expected one of {JOINT_TYPES}, got {self.type!r}")
        conf = as_frozen_array("confidences", self.confidences, shape=(4,), finite=True)
        if np.any(conf < -1e-9) or np.any(conf > 1 + 1e-9):
            raise ValueError(f"confidences: expected values in [0, 1], got {conf}")
        axis = as_frozen_array("axis", self.axis, shape=(3,))
        if self.type in ("prismatic", "revolute"):
            norm = np.linalg.norm(axis) if np.all(np.isfinite(axis)) else np.nan
            if not np.isfinite(norm) or abs(norm - 1.0) > 1e-6:
                raise ValueError(f"axis: a {self.type} joint needs a unit axis, got {axis}")
        point = as_frozen_array("point", self.point, shape=(3,))
        if self.type == "revolute" and not np.all(np.isfinite(point)):
            raise ValueError(f"point: a revolute joint needs a finite point, got {point}")
        q_range = as_frozen_array("q_range", self.q_range, shape=(2,), finite=True)
        if q_range[0] > q_range[1]:
            raise ValueError(f"q_range: expected [min, max], got {q_range}")
        _set(self, "parent", int(self.parent))
        _set(self, "child", int(self.child))
        _set(self, "confidences", conf)
        _set(self, "axis", axis)
        _set(self, "point", point)
        _set(self, "q_range", q_range)
        if self.q is not None:
            _set(self, "q", as_frozen_array("q", self.q, shape=(None,)))


@dataclass(frozen=True, kw_only=True)
class KinematicModel:
    """The bodies and joints perceived so far.

    Fields:
        bodies: the discovered bodies.
        joints: one joint per parent-child edge of the kinematic tree; pairs
            that are disconnected from everything carry a "disconnected" joint
            to the root.
        root: id of the root body (the static background), or -1 for the world.
        frame: "camera" or "world": the frame points and axes are expressed in.
        scale_known: False when lengths are only known up to scale (monocular).
        ok: False while there is too little evidence for a model.
        message: what is missing, when not ok.
    """

    bodies: tuple[DiscoveredBody, ...]
    joints: tuple[DiscoveredJoint, ...]
    root: int = -1
    frame: str = "camera"
    scale_known: bool = True
    ok: bool = True
    message: str = ""

    def __post_init__(self):
        bodies = tuple(self.bodies)
        joints = tuple(self.joints)
        ids = [b.id for b in bodies]
        if len(set(ids)) != len(ids):
            raise ValueError(f"bodies: body ids must be unique, got {ids}")
        known = set(ids) | {-1}
        for i, j in enumerate(joints):
            for end in ("parent", "child"):
                if getattr(j, end) not in known:
                    raise ValueError(
                        f"joints[{i}].{end}: body {getattr(j, end)} is not in the model "
                        f"(bodies {sorted(ids)})"
                    )
        if self.root not in known:
            raise ValueError(f"root: body {self.root} is not in the model")
        if self.frame not in ("camera", "world"):
            raise ValueError(f"frame: expected 'camera' or 'world', got {self.frame!r}")
        _set(self, "bodies", bodies)
        _set(self, "joints", joints)

    def body(self, body_id: int) -> DiscoveredBody:
        """The body with id ``body_id``; ValueError listing the ids if there is none."""
        for b in self.bodies:
            if b.id == body_id:
                return b
        raise ValueError(
            f"body_id: no body {body_id} in the model (bodies {[b.id for b in self.bodies]})"
        )


@dataclass(frozen=True, kw_only=True)
class PushCommand:
    """One interaction for the push controller: approach, push, retract.

    Fields:
        contact_point_W: (3,) where the fingertip first touches the link, world frame, metres.
        direction_W: (3,) push direction in the world frame (normalized on construction).
        distance: how far to push past the contact point, metres (> 0).
        max_force: the cap on the contact force, newtons (> 0).
        link: the perceived body id the push acts on (-1 when not from perception).
        action: a name for the primitive, e.g. "push_major", "pull_diag_pos".
    """

    contact_point_W: np.ndarray
    direction_W: np.ndarray
    distance: float
    max_force: float = 15.0
    link: int = -1
    action: str = ""

    def __post_init__(self):
        p = as_frozen_array("contact_point_W", self.contact_point_W, shape=(3,), finite=True)
        d = np.array(as_frozen_array("direction_W", self.direction_W, shape=(3,), finite=True))
        norm = float(np.linalg.norm(d))
        if norm < 1e-9:
            raise ValueError(f"direction_W: expected a non-zero direction, got {d}")
        d = as_frozen_array("direction_W", d / norm)
        distance = float(self.distance)
        if not np.isfinite(distance) or distance <= 0:
            raise ValueError(f"distance: expected a finite positive distance in m, got {distance}")
        max_force = float(self.max_force)
        if not np.isfinite(max_force) or max_force <= 0:
            raise ValueError(f"max_force: expected a finite positive force in N, got {max_force}")
        _set(self, "contact_point_W", p)
        _set(self, "direction_W", d)
        _set(self, "distance", distance)
        _set(self, "max_force", max_force)
        _set(self, "link", int(self.link))


@dataclass(frozen=True, kw_only=True)
class PushOutcome:
    """What one push did, as the exploring planners remember it.

    Fields:
        command: the push that was made (or asked for, when refused).
        moved: whether the scene moved during it (enough tracked features moved: see
            :func:`perception.tracking.scene_moved`); a push that moved nothing touched
            something static there, or nothing.
        refused: the controller refused the command (out of reach, a path below the
            table): nothing was pushed, and the same push would be refused again.
            ``moved`` is then False.
    """

    command: PushCommand
    moved: bool
    refused: bool = False

    def __post_init__(self):
        if not isinstance(self.command, PushCommand):
            raise ValueError(f"command: expected a PushCommand, got {type(self.command).__name__}")
        _set(self, "moved", bool(self.moved))
        _set(self, "refused", bool(self.refused))
        if self.refused and self.moved:
            raise ValueError("moved: a refused command moved nothing, got moved=True")
