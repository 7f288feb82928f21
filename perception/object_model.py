"""SDFormat models of discovered objects, and their forward kinematics (no pydrake here).

:func:`object_model_sdf` writes a ``KinematicModel`` as SDFormat 1.9 text that Drake's
``Parser`` loads into a ``MultibodyPlant``; :func:`write_object_model` writes it (and
optional convex-hull meshes) to a directory, atomically.

The model's geometry, one link per body:

* visual and collision: the oriented bounding box of the body's points (principal axes
  of the points, extents padded to at least ``min_box_size``); optionally (files only)
  the visual is the points' convex hull, an ``.obj`` written beside the SDF
  (``scipy.spatial.ConvexHull``), when the points span a volume;
* mass and inertia: a solid box of ``density`` (default 500 kg/m^3, like wood) - the
  inertia about the box centre, in its principal axes, always positive definite and
  satisfying the triangle inequality (``min_box_size`` keeps a flat body's box valid).

Frames: the SDF model frame ``M`` is the ``KinematicModel``'s frame (camera or world; a
camera-frame model belongs in the world at ``X_WM = X_WC``, else gravity is wrong). Every
link frame coincides with ``M`` in the observed (first-frame) configuration, so a body's
points are also its link-frame coordinates, and joint axes are written in ``M``:

* revolute / prismatic joints: parent -> child, the joint frame at the axis point (at the
  child's centroid for prismatic), axis and limits (observed ``q_range`` plus a margin);
* rigid joints and static bodies: ``fixed`` joints; the root, when static, is fixed to the
  world; disconnected bodies get no joint (they float).

:func:`forward_kinematics`, :func:`predict_points` and :func:`round_trip_error` are the
numpy forward kinematics of the same tree: set the joints along a trajectory and compare
the points the model predicts with the observed ones (RMS in metres, and in pixels when
the intrinsics are known).
"""

from __future__ import annotations

import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from perception.evidence import DiscoveredBody, KinematicModel

__all__ = [
    "BoxGeometry",
    "ObjectModelConfig",
    "RoundTripReport",
    "body_box",
    "box_inertia",
    "convex_hull_obj",
    "main_points",
    "forward_kinematics",
    "joint_transform",
    "link_name",
    "joint_name",
    "object_model_sdf",
    "predict_points",
    "round_trip_error",
    "write_object_model",
]


@dataclass(frozen=True, kw_only=True)
class ObjectModelConfig:
    """How a discovered model is written.

    Fields:
        density: kg/m^3 of the solid boxes that give mass and inertia (500: wood).
        min_box_size: the smallest box edge, metres (flat bodies get this thickness).
        revolute_margin: radians added on each side of the observed revolute range.
        prismatic_margin: metres added on each side of the observed prismatic range.
        convex_hull_meshes: write the convex hull as the visual (files only).
        stray_share, stray_spacing: the geometry (box and hull) leaves out small groups of
            a body's points, together at most ``stray_share`` of them, that lie apart from
            the rest: farther than ``stray_spacing`` times the body's median spacing
            (nearest-neighbour distance) from every other point (:func:`main_points`).
            Features mislabelled onto a body lie on its neighbour (planar chain task: 4 of
            a link's 99, on the next link, stretched its 16 cm box to 24 cm, and the
            planner pushed the air beyond its end three times). ``stray_share`` 0: off.
    """

    density: float = 500.0
    min_box_size: float = 0.01
    revolute_margin: float = 0.1
    prismatic_margin: float = 0.01
    convex_hull_meshes: bool = True
    stray_share: float = 0.1
    stray_spacing: float = 3.0

    def __post_init__(self):
        for name in ("density", "min_box_size"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: expected a positive value, got {v}")
        for name in ("revolute_margin", "prismatic_margin"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}: expected a non-negative value, got {v}")
        if not (np.isfinite(self.stray_share) and 0 <= self.stray_share < 0.5):
            raise ValueError(f"stray_share: expected a share in [0, 0.5), got {self.stray_share}")
        if not (np.isfinite(self.stray_spacing) and self.stray_spacing > 0):
            raise ValueError(f"stray_spacing: expected a positive factor, got {self.stray_spacing}")


@dataclass(frozen=True, kw_only=True)
class BoxGeometry:
    """An oriented box.

    Fields:
        X_MB: (4, 4) pose of the box centre and axes in the model frame.
        size: (3,) edge lengths, metres.
    """

    X_MB: np.ndarray
    size: np.ndarray


@dataclass(frozen=True, kw_only=True)
class RoundTripReport:
    """How well the model reproduces the observed points.

    Fields:
        rms_m: RMS distance of predicted to observed points over all bodies and frames, m.
        rms_px: the same in pixels (NaN when the intrinsics were not given).
        per_body_m: body id -> RMS, metres.
        num_points: number of point samples compared.
    """

    rms_m: float
    rms_px: float
    per_body_m: dict = field(default_factory=dict)
    num_points: int = 0


def link_name(body_id: int) -> str:
    """The SDF link name of a body."""
    return f"body_{int(body_id)}"


def joint_name(parent: int, child: int) -> str:
    """The SDF joint name between two bodies (``world`` for -1)."""
    p = "world" if parent == -1 else str(int(parent))
    return f"joint_{p}_{int(child)}"


def body_box(points, *, min_box_size: float = 0.01) -> BoxGeometry:
    """The oriented bounding box of ``points``: normal to their least principal axis, and
    in that plane the rectangle of least area around them (OpenCV's rotating calipers,
    ``cv2.minAreaRect``), its longer side first.

    The principal axes alone tilt the box on a link seen unevenly (a scissor blade half
    hidden under the other: 3 degrees, and a face 10 mm outside the blade at its end, where
    the planner pushes it); the least-area rectangle lies along the straight edges that the
    features line. The box's z axis is the least principal axis (a flat link's normal).

    Args:
        points: (M, 3) finite points, M >= 1, metres.
        min_box_size: smallest edge, metres (> 0).

    Returns:
        A :class:`BoxGeometry` with a right-handed rotation.

    Raises:
        ValueError: for a wrong shape, no points, non-finite values or a bad size.
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 1:
        raise ValueError(f"points: expected shape (M >= 1, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("points: expected finite values")
    if not np.isfinite(min_box_size) or min_box_size <= 0:
        raise ValueError(f"min_box_size: expected a positive size in m, got {min_box_size}")
    mean = P.mean(axis=0)
    if P.shape[0] >= 3:
        _, _, Vt = np.linalg.svd(P - mean, full_matrices=False)
        R = Vt.T if Vt.shape[0] == 3 else np.eye(3)
    else:
        R = np.eye(3)
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    local = (P - mean) @ R
    if P.shape[0] >= 3:
        corners = cv2.boxPoints(cv2.minAreaRect(local[:, :2].astype(np.float32)))
        edges = np.diff(corners[:3].astype(float), axis=0)
        lengths = np.linalg.norm(edges, axis=1)
        if lengths.max() > 1e-9:
            u = edges[int(np.argmax(lengths))] / lengths.max()
            turn = np.array([[u[0], -u[1]], [u[1], u[0]]])  # in-plane axes (u, u turned 90)
            R[:, :2] = R[:, :2] @ turn
            local = (P - mean) @ R
    lo, hi = local.min(axis=0), local.max(axis=0)
    size = np.maximum(hi - lo, min_box_size)
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = mean + R @ ((lo + hi) / 2.0)
    return BoxGeometry(X_MB=X, size=size)


def main_points(points, *, share: float = 0.1, spacing: float = 3.0) -> np.ndarray:
    """``points`` without the small groups that lie apart from the rest.

    The points are linked when closer than ``spacing`` times their median nearest-neighbour
    distance (scipy's ``cKDTree`` and ``connected_components``); the groups so linked are
    dropped, smallest first, while together they are at most ``share`` of the points.

    Args:
        points: (M, 3) finite points.
        share: the largest share of the points left out, in [0, 0.5) (0: none).
        spacing: the linking distance in median spacings, > 0.

    Returns:
        (K, 3) the points kept (all of them with fewer than 4, or no small group).
    """
    P = np.asarray(points, dtype=float)
    if share <= 0 or len(P) < 4:
        return P
    tree = cKDTree(P)
    nearest = tree.query(P, k=2)[0][:, 1]
    link = spacing * float(np.median(nearest))
    if not link > 0:
        return P
    _, group = connected_components(tree.sparse_distance_matrix(tree, link), directed=False)
    sizes = np.bincount(group)
    drop, left = [], int(share * len(P))
    for g in np.argsort(sizes, kind="stable"):
        if sizes[g] > left or sizes[g] == sizes.max():
            break
        drop.append(g)
        left -= sizes[g]
    return P[~np.isin(group, drop)] if drop else P


def box_inertia(size, density: float) -> tuple[float, np.ndarray]:
    """Mass (kg) and principal moments (kg m^2) of a solid box about its centre.

    Raises:
        ValueError: for non-positive sizes or density.
    """
    a, b, c = (float(x) for x in np.asarray(size, dtype=float))
    if min(a, b, c) <= 0 or density <= 0:
        raise ValueError(f"size, density: expected positive values, got {(a, b, c)}, {density}")
    m = density * a * b * c
    return m, m / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])


def _rpy(R: np.ndarray) -> np.ndarray:
    """Roll-pitch-yaw (SDFormat/Drake: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    if abs(np.cos(pitch)) > 1e-9:
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = np.arctan2(-R[0, 1], R[1, 1])
    return np.array([roll, pitch, yaw])


def _pose_text(X: np.ndarray) -> str:
    rpy = _rpy(X[:3, :3])
    return " ".join(f"{v:.9g}" for v in (*X[:3, 3], *rpy))


def _vec(v) -> str:
    return " ".join(f"{x:.9g}" for x in v)


def convex_hull_obj(points) -> str | None:
    """Wavefront OBJ text of the convex hull of ``points`` (M, 3), outward faces.

    Returns:
        The OBJ text, or None when the points do not span a volume (fewer than 4 points,
        coplanar or collinear).
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 4:
        return None
    try:
        hull = ConvexHull(P)
    except (QhullError, ValueError):
        return None
    verts = hull.vertices
    index = {v: i + 1 for i, v in enumerate(verts)}
    centre = P[verts].mean(axis=0)
    lines = ["# convex hull of a discovered body's points (ipm)"]
    lines += [f"v {_vec(P[v])}" for v in verts]
    for simplex in hull.simplices:
        a, b, c = (P[i] for i in simplex)
        n = np.cross(b - a, c - a)
        tri = list(simplex)
        if n @ (a - centre) < 0:
            tri = [tri[0], tri[2], tri[1]]
        lines.append("f " + " ".join(str(index[i]) for i in tri))
    return "\n".join(lines) + "\n"


def _check_model(model) -> KinematicModel:
    if not isinstance(model, KinematicModel):
        raise ValueError(f"model: expected a KinematicModel, got {type(model).__name__}")
    if not model.ok:
        raise ValueError(f"model: not ok, there is nothing to write ({model.message})")
    if not model.bodies:
        raise ValueError("model: expected at least one body")
    return model


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", name):
        raise ValueError(
            f"name: expected a model name of letters, digits, '_' or '-', got {name!r}"
        )
    return name


def _limits(joint, config: ObjectModelConfig) -> tuple[float, float]:
    margin = config.revolute_margin if joint.type == "revolute" else config.prismatic_margin
    lo, hi = float(joint.q_range[0]) - margin, float(joint.q_range[1]) + margin
    if joint.q is not None and np.any(np.isfinite(joint.q)):
        q = joint.q[np.isfinite(joint.q)]
        lo, hi = min(lo, float(q.min()) - margin), max(hi, float(q.max()) + margin)
    return lo, hi


def object_model_sdf(
    model: KinematicModel,
    *,
    name: str = "discovered_object",
    config: ObjectModelConfig | None = None,
    mesh_uris: dict | None = None,
    X_WM=None,
) -> str:
    """SDFormat 1.9 text of a discovered model (see the module docstring).

    Args:
        model: an ok ``KinematicModel`` with at least one body.
        name: the SDF model name.
        config: geometry, inertia and limit parameters.
        mesh_uris: optional body id -> URI of a visual mesh (e.g. the convex hull ``.obj``,
            relative to the SDF file or ``file://`` absolute); other bodies use their box.
        X_WM: optional (4, 4) pose of the model frame in the world (``<model><pose>``).

    Returns:
        The SDF text.

    Raises:
        ValueError: if the model is not ok, has no bodies, the name is not a valid SDF
            name, or ``X_WM`` is not a 4x4 transform.
    """
    config = config or ObjectModelConfig()
    model = _check_model(model)
    name = _check_name(name)
    mesh_uris = dict(mesh_uris or {})
    out = ['<?xml version="1.0"?>', '<sdf version="1.9">', f'  <model name="{name}">']
    if X_WM is not None:
        X = np.asarray(X_WM, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise ValueError(f"X_WM: expected a finite (4, 4) transform, got shape {X.shape}")
        out.append(f"    <pose>{_pose_text(X)}</pose>")
    for body in model.bodies:
        out += _link_text(body, config, mesh_uris.get(body.id))
    # The root is the still background, welded to the world, unless the model says it is
    # free (a "disconnected" joint: it slid on the table in an earlier push).
    if model.root != -1 and not any(j.child == model.root for j in model.joints):
        out += [
            f'    <joint name="{joint_name(-1, model.root)}" type="fixed">',
            "      <parent>world</parent>",
            f"      <child>{link_name(model.root)}</child>",
            "    </joint>",
        ]
    for j in model.joints:
        if j.type == "disconnected":
            continue
        if j.parent == -1:
            if j.type != "rigid":
                raise ValueError(
                    f"model: joint {j.parent}->{j.child} of type {j.type} to the world is not "
                    "supported (only rigid or disconnected)"
                )
            parent = "world"
        else:
            parent = link_name(j.parent)
        child = model.body(j.child)
        jn = joint_name(j.parent, j.child)
        if j.type == "rigid":
            out += [
                f'    <joint name="{jn}" type="fixed">',
                f"      <parent>{parent}</parent>",
                f"      <child>{link_name(j.child)}</child>",
                "    </joint>",
            ]
            continue
        origin = j.point if j.type == "revolute" else child.points.mean(axis=0)
        lo, hi = _limits(j, config)
        out += [
            f'    <joint name="{jn}" type="{j.type}">',
            f"      <parent>{parent}</parent>",
            f"      <child>{link_name(j.child)}</child>",
            f'      <pose relative_to="{link_name(j.child)}">{_vec(origin)} 0 0 0</pose>',
            "      <axis>",
            f"        <xyz>{_vec(j.axis)}</xyz>",
            "        <limit>",
            f"          <lower>{lo:.9g}</lower>",
            f"          <upper>{hi:.9g}</upper>",
            "        </limit>",
            "      </axis>",
            "    </joint>",
        ]
    out += ["  </model>", "</sdf>", ""]
    return "\n".join(out)


def _link_text(body: DiscoveredBody, config: ObjectModelConfig, mesh_uri: str | None):
    points = main_points(body.points, share=config.stray_share, spacing=config.stray_spacing)
    box = body_box(points, min_box_size=config.min_box_size)
    mass, moments = box_inertia(box.size, config.density)
    pose = _pose_text(box.X_MB)
    size = _vec(box.size)
    lines = [
        f'    <link name="{link_name(body.id)}">',
        "      <inertial>",
        f"        <pose>{pose}</pose>",
        f"        <mass>{mass:.9g}</mass>",
        "        <inertia>",
        f"          <ixx>{moments[0]:.9g}</ixx>",
        f"          <iyy>{moments[1]:.9g}</iyy>",
        f"          <izz>{moments[2]:.9g}</izz>",
        "          <ixy>0</ixy>",
        "          <ixz>0</ixz>",
        "          <iyz>0</iyz>",
        "        </inertia>",
        "      </inertial>",
        '      <collision name="box">',
        f"        <pose>{pose}</pose>",
        f"        <geometry><box><size>{size}</size></box></geometry>",
        "      </collision>",
    ]
    if mesh_uri:
        lines += [
            '      <visual name="hull">',
            f"        <geometry><mesh><uri>{mesh_uri}</uri></mesh></geometry>",
            "      </visual>",
        ]
    else:
        lines += [
            '      <visual name="box">',
            f"        <pose>{pose}</pose>",
            f"        <geometry><box><size>{size}</size></box></geometry>",
            "      </visual>",
        ]
    lines.append("    </link>")
    return lines


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_object_model(
    model: KinematicModel,
    directory,
    *,
    name: str = "discovered_object",
    config: ObjectModelConfig | None = None,
    X_WM=None,
) -> Path:
    """Writes ``<directory>/<name>.sdf`` (and ``<name>_body_<id>.obj`` hulls) atomically.

    Each file is written to a temporary file in the same directory and renamed, so a
    reader never sees a partial file. The meshes are referenced by relative URIs.

    Args:
        model: an ok ``KinematicModel``.
        directory: where to write (created if missing).
        name: the model and file name.
        config: as :func:`object_model_sdf`; ``convex_hull_meshes`` writes the hulls.
        X_WM: optional (4, 4) model pose in the world.

    Returns:
        The path of the SDF file.

    Raises:
        ValueError: as :func:`object_model_sdf`.
        OSError: if the directory cannot be created or written.
    """
    config = config or ObjectModelConfig()
    model = _check_model(model)
    name = _check_name(name)
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    uris = {}
    if config.convex_hull_meshes:
        for body in model.bodies:
            obj = convex_hull_obj(
                main_points(body.points, share=config.stray_share, spacing=config.stray_spacing)
            )
            if obj is None:
                continue
            mesh = folder / f"{name}_{link_name(body.id)}.obj"
            _atomic_write(mesh, obj)
            uris[body.id] = mesh.name
    text = object_model_sdf(model, name=name, config=config, mesh_uris=uris, X_WM=X_WM)
    path = folder / f"{name}.sdf"
    _atomic_write(path, text)
    return path


# --------------------------------------------------------------------------------------
# Forward kinematics and the round trip.
# --------------------------------------------------------------------------------------


def joint_transform(joint, q) -> np.ndarray:
    """(T, 4, 4) motion of the child relative to the parent for joint coordinates ``q``.

    Revolute: rotation by ``q`` (right-handed) about ``axis`` through ``point``; prismatic:
    translation ``q * axis``; rigid and disconnected: identity.
    """
    q = np.atleast_1d(np.asarray(q, dtype=float))
    X = np.tile(np.eye(4), (q.shape[0], 1, 1))
    if joint.type == "revolute":
        a = joint.axis / np.linalg.norm(joint.axis)
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
        R = np.eye(3)[None] + s * K[None] + (1 - c) * (K @ K)[None]
        X[:, :3, :3] = R
        X[:, :3, 3] = joint.point - np.einsum("tij,j->ti", R, joint.point)
    elif joint.type == "prismatic":
        X[:, :3, 3] = q[:, None] * (joint.axis / np.linalg.norm(joint.axis))[None]
    return X


def forward_kinematics(model: KinematicModel, q: dict | None = None, *, base_poses=None) -> dict:
    """Pose of every body relative to its observed configuration, ``X_M_B(t)``.

    Args:
        model: the kinematic model.
        q: child body id -> (T,) joint coordinates (default: each joint's observed ``q``;
            a joint without ``q`` stays at 0).
        base_poses: optional body id -> (T, 4, 4) poses (in ``M``) of bodies whose motion
            is not given by a joint (a free body, or the top body when the root is the
            world); identity otherwise.

    Returns:
        body id -> (T, 4, 4); a body's points at frame t are ``X[t] @ p``.

    Raises:
        ValueError: if the frame counts disagree or no frame count can be inferred.
    """
    q = dict(q or {})
    base_poses = dict(base_poses or {})
    joints = {j.child: j for j in model.joints}
    for j in model.joints:
        if j.child not in q and j.q is not None and j.type in ("revolute", "prismatic"):
            q[j.child] = np.nan_to_num(np.asarray(j.q, dtype=float))
    lengths = {len(np.atleast_1d(v)) for v in q.values()} | {
        np.asarray(v).shape[0] for v in base_poses.values()
    }
    if len(lengths) > 1:
        raise ValueError(f"q, base_poses: frame counts disagree: {sorted(lengths)}")
    num_t = lengths.pop() if lengths else 1
    poses: dict[int, np.ndarray] = {}

    def pose(b: int, depth: int = 0) -> np.ndarray:
        if b in poses:
            return poses[b]
        if depth > len(model.bodies) + 1:
            raise ValueError("model: the joints form a cycle")
        j = joints.get(b)
        if b in base_poses:
            X = np.asarray(base_poses[b], dtype=float)
        elif j is None or j.parent == -1 or j.type == "disconnected":
            X = np.tile(np.eye(4), (num_t, 1, 1))
        else:
            X_parent = pose(j.parent, depth + 1) if j.parent != -1 else np.eye(4)
            qj = q.get(b, np.zeros(num_t))
            X = X_parent @ joint_transform(j, np.broadcast_to(qj, (num_t,)))
        poses[b] = X
        return X

    for body in model.bodies:
        pose(body.id)
    return poses


def predict_points(model: KinematicModel, q: dict | None = None, *, base_poses=None) -> dict:
    """Body id -> (M, T, 3) the bodies' points moved by :func:`forward_kinematics`."""
    poses = forward_kinematics(model, q, base_poses=base_poses)
    out = {}
    for body in model.bodies:
        X = poses[body.id]
        out[body.id] = np.einsum("tij,mj->mti", X[:, :3, :3], body.points) + X[:, :3, 3][None]
    return out


def round_trip_error(
    model: KinematicModel,
    observed: dict,
    *,
    q: dict | None = None,
    base_poses=None,
    K=None,
    X_CM=None,
) -> RoundTripReport:
    """Compares the model's predicted point positions with observed ones.

    Args:
        model: the kinematic model (its bodies' points are the first-frame positions).
        observed: body id -> (M, T, 3) observed positions of that body's points, in the
            model frame, in the order of ``DiscoveredBody.points`` (NaN where missing).
        q: joint coordinates per child (default: the joints' observed ``q``).
        base_poses: as :func:`forward_kinematics`.
        K: optional (3, 3) camera intrinsics for an error in pixels.
        X_CM: (4, 4) pose of the model frame in the camera (identity when the model is in
            the camera frame; needed with ``K`` for a world-frame model).

    Returns:
        A :class:`RoundTripReport`.

    Raises:
        ValueError: for an unknown body id, mismatched shapes, or ``K`` without ``X_CM`` for
            a world-frame model.
    """
    predicted = predict_points(model, q, base_poses=base_poses)
    if K is not None:
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3):
            raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
        if X_CM is None:
            if model.frame != "camera":
                raise ValueError("X_CM: a world-frame model needs the camera pose for pixels")
            X_CM = np.eye(4)
        X_CM = np.asarray(X_CM, dtype=float)
    errors_m, errors_px, per_body = [], [], {}
    for b, obs in observed.items():
        if b not in predicted:
            raise ValueError(f"observed: body {b} is not in the model")
        obs = np.asarray(obs, dtype=float)
        pred = predicted[b]
        if obs.shape != pred.shape:
            raise ValueError(f"observed[{b}]: expected shape {pred.shape}, got {obs.shape}")
        good = np.all(np.isfinite(obs), axis=2)
        d = np.linalg.norm(pred - obs, axis=2)[good]
        per_body[b] = float(np.sqrt(np.mean(d**2))) if d.size else float("nan")
        errors_m.append(d)
        if K is not None:

            def project(p):
                pc = p @ X_CM[:3, :3].T + X_CM[:3, 3]
                uvw = pc @ K.T
                return uvw[..., :2] / uvw[..., 2:3]

            e = np.linalg.norm(project(pred) - project(np.nan_to_num(obs)), axis=2)[good]
            errors_px.append(e)
    all_m = np.concatenate(errors_m) if errors_m else np.zeros(0)
    rms_m = float(np.sqrt(np.mean(all_m**2))) if all_m.size else float("nan")
    rms_px = float("nan")
    if errors_px:
        all_px = np.concatenate(errors_px)
        rms_px = float(np.sqrt(np.mean(all_px**2))) if all_px.size else float("nan")
    return RoundTripReport(
        rms_m=rms_m, rms_px=rms_px, per_body_m=per_body, num_points=int(all_m.size)
    )
