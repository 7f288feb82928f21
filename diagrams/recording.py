"""Recorded scripted interactions on catalog scenes, with per-feature ground truth.

:func:`record_interaction` builds the station with one catalog object and the
:class:`~systems.push_controller.PushController` (through
:func:`diagrams.demo.build_push_diagram`), runs a short scripted interaction that
works every joint of the object, tracks LK features in the rendered images the
whole time, and returns a :class:`Recording`:

* the :class:`~perception.evidence.FeatureTracks` of the interaction (``xyz`` from
  the depth image, ``first_image``, ``X_WC``, ``K``), exactly what perception gets;
* each feature's TRUE body from the label image (the body index at its
  first-frame position, -1 when the pixel shows no body of the object), and the
  label under it in every frame, so a feature that drifts off its body is seen;
* the true pose of every object body and every joint coordinate per frame, and
  the catalog ground truth (first and last frame).

Ground truth is for benchmarks, tests and evaluation only: the pushes here are
aimed with it (that is what *scripted* means), perception never reads it.

The pushes (:class:`ScriptedPush`), one per joint by default (:func:`default_pushes`:
the first ``auto``, the others ``force``, since a second arm approach would sweep the
arm through the view and lose the features tracked so far):

* ``method="arm"``: the fingertip pushes the joint's child. A revolute child is
  pushed, perpendicular to the lever, at the surface point with the largest
  horizontal moment about the axis; a prismatic child along its axis at its
  trailing face; a free body away from the arm. A child with a catalog hook
  point (a bar handle) is pulled from behind the handle when the motion it needs
  points out of the handle's face. The sign goes toward the farther joint limit.
* ``method="force"``: a constant force (``force_n``) on the child, along the same
  direction, for ``duration_s`` through the plant's applied-force input: the
  elevator's doors have no edge a fingertip can reach (the scene says "a scripted
  push or force moves them").
* ``method="auto"`` (default): the arm first; if the joint moved less than
  ``min_motion`` (5 degrees / 10 mm; the largest excursion during the push counts, so
  a screen that springs back after the push has moved) the force follows.

Tracking runs in the recording loop on :class:`perception.tracking.FeatureTrackerCore`
(the algorithm inside the :class:`~systems.feature_tracker.FeatureTracker` system),
at the camera's frame times, with the arm's pixels masked as the system does, so
that the label image of the very frame each feature is read in is at hand. By
default tracking starts when the first push reaches its push phase: the arm's
approach sweeps through the camera's view and would lose most features. Frames
are sampled half a frame period after each camera tick: the image is the tick's,
the true poses are the state half a period later (at 4 cm/s, 0.7 mm).

Recordings are saved as ``.npz`` (arrays) plus ``.json`` (ground truth and the
push log) by :meth:`Recording.save` and read by :meth:`Recording.load`;
:func:`load_or_record` keeps a cache folder (``out/recordings/`` by default).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce

from diagrams.demo import PushDiagram, build_push_diagram, execute_push, link_points_W
from diagrams.objects import (
    BodyGroundTruth,
    JointGroundTruth,
    ObjectGroundTruth,
    get_object,
)
from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario
from perception.evidence import FeatureTracks, PushCommand
from perception.tracking import FeatureTrackerCore, TrackerConfig
from systems.push_controller import Phase, PushControllerConfig

__all__ = [
    "DEFAULT_CACHE_DIR",
    "METHODS",
    "Recording",
    "ScriptedPush",
    "aim_push",
    "default_pushes",
    "load_or_record",
    "record_interaction",
]

#: The push methods of :class:`ScriptedPush`.
METHODS = ("arm", "force", "auto")

#: Where :func:`load_or_record` keeps recordings (``out/`` is ignored by git).
DEFAULT_CACHE_DIR = Path("out") / "recordings"

#: Label stored for a frame where a feature is not valid.
_INVALID = -2
#: Label-image value of pixels that show no body of the object (after mapping).
_NOT_OBJECT = 255


@dataclass(frozen=True, kw_only=True)
class ScriptedPush:
    """One scripted push on the child of a ground-truth joint.

    Fields:
        joint: the ground-truth joint whose child is pushed (its name).
        method: "arm" (fingertip push), "force" (applied force) or "auto" (arm, then
            force if the joint moved too little).
        distance: push distance past the contact point, m.
        max_force: the controller's force cap, N.
        max_turn_deg: an arm push on a revolute joint is shortened to about this turn.
        force_n: the applied force of the "force" method, N.
        duration_s: how long the applied force acts, s.
        min_motion: (degrees, millimetres) a joint must move for "auto" to be satisfied.
    """

    joint: str
    method: str = "auto"
    distance: float = 0.15
    max_force: float = 15.0
    max_turn_deg: float = 40.0
    force_n: float = 6.0
    duration_s: float = 1.2
    min_motion: tuple[float, float] = (5.0, 10.0)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, got {self.method!r}")
        for name in ("distance", "max_force", "force_n", "duration_s"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a positive number, got {value}")


def default_pushes(truth: ObjectGroundTruth) -> tuple[ScriptedPush, ...]:
    """One push per revolute/prismatic joint with a movable child.

    The first is an ``auto`` push (the arm, a force if the arm moved it too little), the
    others are ``force`` pushes: a second arm approach would sweep the arm through the
    camera's view and lose most of the features tracked so far. An object without such
    a joint (the shelf on wheels) gets pushes on its free bodies (their "disconnected"
    joints to the world) instead.

    Args:
        truth: the object's ground truth.

    Returns:
        The pushes, in the order of the object's joints.
    """
    movable = {b.name for b in truth.movable_bodies()}
    pushes = [
        ScriptedPush(joint=j.name)
        for j in truth.joints
        if j.type in ("revolute", "prismatic") and j.child in movable
    ]
    if not pushes:
        pushes = [
            ScriptedPush(joint=j.name)
            for j in truth.joints
            if j.type == "disconnected" and j.child in movable
        ]
    return tuple(
        p if k == 0 else dataclasses.replace(p, method="force") for k, p in enumerate(pushes)
    )


def _horizontal(v: np.ndarray) -> np.ndarray:
    h = np.array([v[0], v[1], 0.0])
    n = np.linalg.norm(h)
    return h / n if n > 1e-9 else h


def _toward_range(joint: JointGroundTruth) -> float:
    """+1 to move toward the upper limit, -1 toward the lower (the farther one)."""
    lo, hi, q = joint.lower, joint.upper, joint.q
    if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(q)):
        return 1.0
    return 1.0 if hi - q >= q - lo else -1.0


def _boundary_point(points: np.ndarray, through: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The point of ``points`` nearest ``through``'s line along ``d`` that trails most."""
    side = np.cross([0.0, 0.0, 1.0], d)
    rel = points - through
    lateral = np.abs(rel @ side)
    vertical = np.abs(rel[:, 2])
    for lat, ver in ((0.01, 0.015), (0.02, 0.03), (np.inf, np.inf)):
        band = (lateral <= lat) & (vertical <= ver)
        if np.count_nonzero(band) >= 3:
            break
    s = rel[band] @ d
    return points[band][int(np.argmin(s))]


def push_direction(
    joint: JointGroundTruth,
    child: BodyGroundTruth,
    points_W: np.ndarray,
    toward: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The horizontal direction that works ``joint`` and the point to push at.

    Args:
        joint: the joint (ground truth, world frame).
        child: its child body.
        points_W: (N, 3) surface points of the child, world frame, m.
        toward: +1 to move the joint toward its upper limit, -1 toward its lower; None:
            toward the farther one.

    Returns:
        (d, p): unit horizontal direction and the aimed point on the child, m.
    """
    if toward not in (None, 1, -1):
        raise ValueError(f"toward: expected +1, -1 or None, got {toward!r}")
    way = _toward_range(joint) if toward is None else float(toward)
    height_ok = (points_W[:, 2] >= 0.02) & (points_W[:, 2] <= 0.30)
    pts = points_W[height_ok] if np.count_nonzero(height_ok) >= 3 else points_W
    centre = pts.mean(axis=0)
    if joint.type == "revolute":
        a = joint.axis_W / np.linalg.norm(joint.axis_W)
        r = pts - joint.point_W
        r = r - np.outer(r @ a, a)
        m = np.cross(a, r) * way
        m_h = m.copy()
        m_h[:, 2] = 0.0
        score = np.linalg.norm(m_h, axis=1)  # |r| * |horizontal part of the motion|
        k = int(np.argmax(score))
        return _horizontal(m_h[k]), pts[k]
    if joint.type == "prismatic":
        d = _horizontal(joint.axis_W * way)
        return d, centre
    d = _horizontal(child.X_WB[:3, 3] if np.linalg.norm(child.X_WB[:2, 3]) > 0 else centre)
    return d, centre


def _limit_turn(joint: JointGroundTruth, p_W, distance: float, max_turn_deg: float) -> float:
    """``distance`` capped at lever x ``max_turn_deg`` for a revolute joint (>= 2 cm)."""
    if joint.type != "revolute":
        return distance
    a = joint.axis_W / np.linalg.norm(joint.axis_W)
    r = np.asarray(p_W, dtype=float) - joint.point_W
    lever = float(np.linalg.norm(r - (r @ a) * a))
    return float(np.clip(lever * math.radians(max_turn_deg), 0.02, distance))


def aim_push(
    pd: PushDiagram,
    object_key: str,
    joint_name: str,
    *,
    distance: float = 0.15,
    max_force: float = 15.0,
    max_turn_deg: float = 40.0,
    toward: float | None = None,
) -> tuple[PushCommand, np.ndarray, str]:
    """The fingertip push that works ``joint_name`` at the current configuration.

    Args:
        pd: the push diagram.
        object_key: the object's key in ``pd.station.objects``.
        joint_name: the ground-truth joint to work.
        distance: push distance, m.
        max_force: force cap, N.
        max_turn_deg: a revolute push is shortened to about this turn of the joint
            (distance = lever x angle), so that a lid or a screen is not slammed shut
            (which hides its features).
        toward: +1 to move the joint toward its upper limit, -1 toward its lower; None:
            toward the farther one.

    Returns:
        (command, p_W, how): the command, the aimed point on the child (for a force) and
        "hook" or "push".

    Raises:
        ValueError: unknown joint, or a joint type that no push works (rigid).
    """
    obj, instances = pd.station.objects[object_key]
    truth = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
    joint = truth.joint(joint_name)
    if joint.type == "rigid":
        raise ValueError(f"joint_name: {joint_name!r} is rigid; no push moves it")
    child = truth.body(joint.child)
    points = link_points_W(pd.station, pd.plant_context, child.name)
    d, p = push_direction(joint, child, points, toward)
    radius = PushControllerConfig().fingertip_radius
    offset = PushControllerConfig().pre_push_offset
    for body_name, p_BH in obj.hook_points.values():
        if body_name != child.name:
            continue
        X_WB = child.X_WB
        hook_W = X_WB[:3, :3] @ np.asarray(p_BH) + X_WB[:3, 3]
        out_W = X_WB[:3, :3] @ np.array([0.0, -1.0, 0.0])  # bar handles stand at -y
        if joint.type == "revolute":
            d, _ = push_direction(joint, child, hook_W[None, :], toward)
        if d @ out_W > 0.5:
            distance = _limit_turn(joint, hook_W, distance, max_turn_deg)
            contact = hook_W + (radius + offset) * d
            command = PushCommand(
                contact_point_W=contact,
                direction_W=d,
                distance=distance,
                max_force=max_force,
                action=f"pull:{joint_name}",
            )
            return command, hook_W, "hook"
    contact = _boundary_point(points, p, d)
    contact = contact.copy()
    contact[2] = max(contact[2], radius + 0.001)
    distance = _limit_turn(joint, contact, distance, max_turn_deg)
    command = PushCommand(
        contact_point_W=contact,
        direction_W=d,
        distance=distance,
        max_force=max_force,
        action=f"push:{joint_name}",
    )
    return command, p, "push"


@dataclass(frozen=True, kw_only=True)
class Recording:
    """One recorded scripted interaction with its ground truth.

    Fields:
        object_name: the catalog object (or file path) recorded.
        tracks: the feature tracks perception gets.
        true_label: (N,) body index (= render label) of the body each feature shows in
            its first valid frame; -1 when the pixel shows no body of the object.
        label_track: (N, T) int32 the label under each feature in every frame
            (-1 not on the object, -2 where the feature is not valid).
        body_names: (B,) names of the object's bodies.
        body_indices: (B,) their body indices (the labels).
        body_fixed: (B,) True for bodies welded to the world.
        body_poses: (B, T, 4, 4) X_WB of every body in every frame.
        joint_names: (J,) the object's joints.
        joint_q: (J, T) joint coordinates per frame (rad or m; NaN for joints that are
            not one degree of freedom).
        truth: the catalog ground truth at the first frame.
        truth_final: the catalog ground truth at the last frame.
        pushes: the log of the scripted pushes (one dict each: joint, method used,
            phase, status, how far the joint moved).
        sim_time_s: simulated seconds; wall_time_s: seconds it took.
    """

    object_name: str
    tracks: FeatureTracks
    true_label: np.ndarray
    label_track: np.ndarray
    body_names: tuple[str, ...]
    body_indices: np.ndarray
    body_fixed: np.ndarray
    body_poses: np.ndarray
    joint_names: tuple[str, ...]
    joint_q: np.ndarray
    truth: ObjectGroundTruth
    truth_final: ObjectGroundTruth
    pushes: tuple[dict, ...] = ()
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0

    def __post_init__(self):
        n, num_t = self.tracks.num_features, self.tracks.num_frames
        for name, shape in (
            ("true_label", (n,)),
            ("label_track", (n, num_t)),
            ("body_poses", (len(self.body_names), num_t, 4, 4)),
            ("joint_q", (len(self.joint_names), num_t)),
        ):
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {got}")

    def label_consistency(self) -> np.ndarray:
        """(N,) share of each feature's valid frames that show its true label."""
        valid = self.label_track != _INVALID
        same = (self.label_track == self.true_label[:, None]) & valid
        count = valid.sum(axis=1)
        return np.where(count > 0, same.sum(axis=1) / np.maximum(count, 1), 0.0)

    def moving_groups(
        self, *, min_translation: float = 0.005, min_rotation_deg: float = 2.0
    ) -> dict[int, int]:
        """Groups the bodies by what moved relative to what in this recording.

        Two bodies are in one group when their relative pose changed by less than the
        thresholds over the whole recording (they moved as one rigid body); features
        not on the object (label -1) belong with the bodies fixed to the world, and a
        world-fixed body is always in the static group.

        Args:
            min_translation: relative translation (of the body origin), m.
            min_rotation_deg: relative rotation, degrees.

        Returns:
            label (body index, and -1) -> group id; the static group (the world) is 0.
        """
        num_b = len(self.body_names)
        world = np.tile(np.eye(4), (self.tracks.num_frames, 1, 1))
        poses = [world] + [self.body_poses[b] for b in range(num_b)]
        fixed = [True] + [bool(f) for f in self.body_fixed]
        parent = list(range(num_b + 1))

        def find(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        def rigid(a, b):
            if fixed[a] and fixed[b]:
                return True
            rel = np.linalg.inv(poses[a][0]) @ poses[b][0]
            cur = np.linalg.inv(poses[a]) @ poses[b]
            dev = np.linalg.inv(rel) @ cur
            trans = np.linalg.norm(dev[:, :3, 3], axis=1).max()
            cos = np.clip((np.trace(dev[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)
            rot = np.degrees(np.arccos(cos)).max()
            return trans < min_translation and rot < min_rotation_deg

        for a in range(num_b + 1):
            for b in range(a + 1, num_b + 1):
                if rigid(a, b):
                    parent[find(b)] = find(a)
        roots = {}
        groups = {-1: 0}
        roots[find(0)] = 0
        for b in range(num_b):
            r = find(b + 1)
            if r not in roots:
                roots[r] = len(roots)
            groups[int(self.body_indices[b])] = roots[r]
        return groups

    def true_groups(self, **kwargs) -> np.ndarray:
        """(N,) the moving group (see :meth:`moving_groups`) of each feature's true body."""
        groups = self.moving_groups(**kwargs)
        return np.array([groups.get(int(label), 0) for label in self.true_label], dtype=np.int64)

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        """Saves to ``path`` (``.npz``) and ``path`` with suffix ``.json``.

        Returns:
            The ``.npz`` path.
        """
        path = Path(path).with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        tr = self.tracks
        arrays = dict(
            ids=tr.ids,
            uv=tr.uv,
            valid=tr.valid,
            colors=tr.colors,
            t=tr.t,
            K=tr.K,
            image_size=np.asarray(tr.image_size),
            true_label=self.true_label,
            label_track=self.label_track,
            body_indices=self.body_indices,
            body_fixed=self.body_fixed,
            body_poses=self.body_poses,
            joint_q=self.joint_q,
        )
        for name in ("xyz", "first_image", "X_WC", "arm_distance_px"):
            if getattr(tr, name) is not None:
                arrays[name] = getattr(tr, name)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
        meta = dict(
            object_name=self.object_name,
            body_names=list(self.body_names),
            joint_names=list(self.joint_names),
            truth=_truth_to_json(self.truth),
            truth_final=_truth_to_json(self.truth_final),
            pushes=list(self.pushes),
            sim_time_s=self.sim_time_s,
            wall_time_s=self.wall_time_s,
        )
        path.with_suffix(".json").write_text(json.dumps(meta, indent=1))
        return path

    @classmethod
    def load(cls, path: str | Path) -> Recording:
        """Reads a recording written by :meth:`save`.

        Raises:
            ValueError: if either file is missing or malformed.
        """
        path = Path(path).with_suffix(".npz")
        meta_path = path.with_suffix(".json")
        if not path.is_file() or not meta_path.is_file():
            raise ValueError(f"path: expected {path} and {meta_path}, one is missing")
        try:
            meta = json.loads(meta_path.read_text())
            with np.load(path) as z:
                a = {k: z[k] for k in z.files}
            tracks = FeatureTracks(
                ids=a["ids"],
                uv=a["uv"],
                valid=a["valid"],
                colors=a["colors"],
                t=a["t"],
                K=a["K"],
                image_size=tuple(int(v) for v in a["image_size"]),
                xyz=a.get("xyz"),
                first_image=a.get("first_image"),
                X_WC=a.get("X_WC"),
                arm_distance_px=a.get("arm_distance_px"),
            )
            return cls(
                object_name=meta["object_name"],
                tracks=tracks,
                true_label=a["true_label"],
                label_track=a["label_track"],
                body_names=tuple(meta["body_names"]),
                body_indices=a["body_indices"],
                body_fixed=a["body_fixed"],
                body_poses=a["body_poses"],
                joint_names=tuple(meta["joint_names"]),
                joint_q=a["joint_q"],
                truth=_truth_from_json(meta["truth"]),
                truth_final=_truth_from_json(meta["truth_final"]),
                pushes=tuple(meta["pushes"]),
                sim_time_s=float(meta["sim_time_s"]),
                wall_time_s=float(meta["wall_time_s"]),
            )
        except (KeyError, TypeError, json.JSONDecodeError) as e:
            raise ValueError(f"path: {path} is not a recording: {e}") from e


def _truth_to_json(truth: ObjectGroundTruth) -> dict:
    return dict(
        name=truth.name,
        bodies=[
            dict(
                name=b.name,
                model=b.model,
                body_index=b.body_index,
                X_WB=np.asarray(b.X_WB).tolist(),
                fixed_to_world=b.fixed_to_world,
            )
            for b in truth.bodies
        ],
        joints=[
            {
                f.name: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
                for f in dataclasses.fields(j)
                for v in [getattr(j, f.name)]
            }
            for j in truth.joints
        ],
    )


def _truth_from_json(data: dict) -> ObjectGroundTruth:
    return ObjectGroundTruth(
        name=data["name"],
        bodies=tuple(BodyGroundTruth(**b) for b in data["bodies"]),
        joints=tuple(JointGroundTruth(**j) for j in data["joints"]),
    )


# ---------------------------------------------------------------------- recording
class _Recorder:
    """Per-frame recording: tracker, label images and true poses."""

    def __init__(self, pd: PushDiagram, key: str, config: TrackerConfig):
        self.pd = pd
        self.key = key
        station = pd.station
        cam = station.camera
        self.port = {
            name: station.diagram.GetOutputPort(f"{cam.name}.{name}")
            for name in ("rgb_image", "depth_image", "label_image")
        }
        self.station_context = station.diagram.GetMyContextFromRoot(pd.context)
        self.core = FeatureTrackerCore(cam.K, config=config, X_WC=cam.X_WC)
        obj, instances = station.objects[key]
        plant = station.plant
        self.bodies = [plant.get_body(b) for m in instances for b in plant.GetBodyIndices(m)]
        self.joints = [plant.get_joint(j) for m in instances for j in plant.GetJointIndices(m)]
        self.object_labels = np.array([int(b.index()) for b in self.bodies])
        self.arm_labels = np.array(sorted(pd.arm_bodies))
        lut = np.full(65536, _NOT_OBJECT, dtype=np.uint8)
        lut[self.object_labels] = np.arange(len(self.object_labels), dtype=np.uint8)
        self.lut = lut
        self.labels: list[np.ndarray] = []
        self.poses: list[np.ndarray] = []
        self.q: list[np.ndarray] = []
        self.active = False  # frames are recorded once this is True

    def frame(self) -> None:
        if not self.active:
            return
        ctx = self.station_context
        rgba = np.asarray(self.port["rgb_image"].Eval(ctx).data)
        depth = np.asarray(self.port["depth_image"].Eval(ctx).data)[:, :, 0]
        label = np.asarray(self.port["label_image"].Eval(ctx).data)[:, :, 0]
        mask = np.isin(label, self.arm_labels)
        t = self.pd.context.get_time()
        if not self.core.started:
            self.core.start(rgba, t=t, mask=mask, depth=depth)
        elif t > self.core.last_time:
            self.core.step(rgba, t, mask=mask, depth=depth)
        else:
            return
        self.labels.append(self.lut[label.astype(np.int64) & 0xFFFF])
        plant = self.pd.station.plant
        pc = self.pd.plant_context
        self.poses.append(
            np.stack([plant.EvalBodyPoseInWorld(pc, b).GetAsMatrix4() for b in self.bodies])
        )
        q = []
        for j in self.joints:
            q.append(float(j.GetOnePosition(pc)) if j.num_positions() == 1 else np.nan)
        self.q.append(np.array(q))

    def advance(self, duration: float) -> None:
        """Simulates ``duration`` seconds, one camera frame at a time."""
        period = 1.0 / self.pd.station.camera.fps
        end = self.pd.context.get_time() + duration
        while self.pd.context.get_time() < end - 1e-9:
            self.pd.simulator.AdvanceTo(self.pd.context.get_time() + period)
            self.frame()


def _feature_labels(core: FeatureTrackerCore, labels: list[np.ndarray], object_labels):
    tracks = core.tracks()
    n, num_t = tracks.num_features, tracks.num_frames
    width, height = tracks.image_size
    label_track = np.full((n, num_t), _INVALID, dtype=np.int32)
    for k in range(num_t):
        rows = np.flatnonzero(tracks.valid[:, k])
        uv = tracks.uv[rows, k]
        u = np.clip(np.rint(uv[:, 0]).astype(int), 0, width - 1)
        v = np.clip(np.rint(uv[:, 1]).astype(int), 0, height - 1)
        mapped = labels[k][v, u].astype(np.int64)
        out = np.where(
            mapped == _NOT_OBJECT, -1, object_labels[np.minimum(mapped, len(object_labels) - 1)]
        )
        label_track[rows, k] = out
    first = np.argmax(tracks.valid, axis=1)
    true_label = label_track[np.arange(n), first].astype(np.int64)
    true_label[true_label == _INVALID] = -1
    return tracks, true_label, label_track


def _moved(
    before: ObjectGroundTruth, after: ObjectGroundTruth, joint_name: str
) -> tuple[str, float]:
    j0, j1 = before.joint(joint_name), after.joint(joint_name)
    if j0.type == "revolute":
        return "deg", float(np.degrees(j1.q - j0.q))
    if j0.type == "prismatic":
        return "mm", float(1000 * (j1.q - j0.q))
    X0, X1 = before.body(j0.child).X_WB, after.body(j0.child).X_WB
    return "mm", float(1000 * np.linalg.norm(X1[:3, 3] - X0[:3, 3]))


def _peak_excursion(rec: _Recorder, joint_name: str, first_frame: int) -> float | None:
    """Largest excursion (deg / mm) of a one-dof joint over the frames since ``first_frame``."""
    names = [j.name() for j in rec.joints]
    if joint_name not in names or len(rec.q) <= first_frame:
        return None
    k = names.index(joint_name)
    joint = rec.joints[k]
    if joint.num_positions() != 1:
        return None
    q = np.array([frame[k] for frame in rec.q[max(first_frame - 1, 0) :]])
    dq = q - q[0]
    peak = float(dq[int(np.argmax(np.abs(dq)))])
    return float(np.degrees(peak)) if joint.type_name() == "revolute" else 1000 * peak


def _apply_force(pd: PushDiagram, body_name: str, p_W, f_W) -> None:
    plant = pd.station.plant
    port = plant.get_applied_spatial_force_input_port()
    # A zero force rather than an empty list: pydrake cannot type an empty list.
    body = plant.GetBodyByName(body_name)
    X_WB = plant.EvalBodyPoseInWorld(pd.plant_context, body)
    force = ExternallyAppliedSpatialForce()
    force.body_index = body.index()
    force.p_BoBq_B = X_WB.inverse() @ np.asarray(p_W, dtype=float)
    force.F_Bq_W = SpatialForce(
        np.zeros(3), np.zeros(3) if f_W is None else np.asarray(f_W, dtype=float)
    )
    port.FixValue(pd.plant_context, [force])


def record_interaction(
    object_name_or_path: str,
    *,
    pushes: Sequence[ScriptedPush] | None = None,
    width: int = 640,
    height: int = 480,
    fps: float = 30.0,
    seed: int = 0,
    aim_jitter_m: float = 0.0,
    settle_s: float = 0.3,
    push_timeout_s: float = 12.0,
    track_from: str = "push",
    tracker_config: TrackerConfig = TrackerConfig(),  # noqa: B008 (frozen dataclass)
    progress: Callable[[str], None] | None = None,
) -> Recording:
    """Records one scripted interaction on a catalog object (see the module docstring).

    Args:
        object_name_or_path: a catalog name (``diagrams.objects.object_names()``) or a
            model file path.
        pushes: the scripted pushes, in order; :func:`default_pushes` if None.
        width, height: camera image size, pixels.
        fps: camera (and tracking) rate, frames per second.
        seed: seeds the generator of the aim jitter.
        aim_jitter_m: standard deviation of a random horizontal shift of each arm
            push's contact point across the push direction, m (0: none).
        settle_s: simulated time recorded before the first and after the last push, s.
        push_timeout_s: simulated time allowed per arm push, s.
        track_from: "push": tracking starts when the first arm push reaches its push
            phase (or at the first force push), so that the arm's approach through the
            camera's view does not wipe out the features; "start": from the first frame.
        tracker_config: the LK tracker's parameters.
        progress: optional callback taking a line of progress text.

    Returns:
        The :class:`Recording`.

    Raises:
        ValueError: bad sizes or rates, an unknown object or joint, or no frame recorded.
    """
    for name, value in (("width", width), ("height", height)):
        if int(value) != value or value < 16:
            raise ValueError(f"{name}: expected an integer >= 16 pixels, got {value}")
    if not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps: expected a positive rate, got {fps}")
    if not math.isfinite(settle_s) or settle_s < 0:
        raise ValueError(f"settle_s: expected a time >= 0 in s, got {settle_s}")
    if track_from not in ("push", "start"):
        raise ValueError(f"track_from: expected 'push' or 'start', got {track_from!r}")
    if not math.isfinite(aim_jitter_m) or aim_jitter_m < 0:
        raise ValueError(f"aim_jitter_m: expected >= 0 m, got {aim_jitter_m}")
    rng = np.random.default_rng(seed)
    obj = get_object(object_name_or_path)
    wall0 = time.perf_counter()
    pd = build_push_diagram(
        Scenario(
            objects=[ObjectPlacement(name=str(object_name_or_path))],
            camera=CameraConfig(width=int(width), height=int(height), fps=float(fps)),
        )
    )
    key = next(iter(pd.station.objects))
    obj, instances = pd.station.objects[key]
    plant = pd.station.plant
    first_body = plant.get_body(plant.GetBodyIndices(instances[0])[0]).name()
    _apply_force(pd, first_body, np.zeros(3), None)

    def truth_now() -> ObjectGroundTruth:
        return obj.ground_truth(plant, pd.plant_context, instances)

    truth0 = truth_now()
    pushes = default_pushes(truth0) if pushes is None else tuple(pushes)
    for p in pushes:
        if not isinstance(p, ScriptedPush):
            raise ValueError(f"pushes: expected ScriptedPush values, got {type(p).__name__}")
        truth0.joint(p.joint)  # raises ValueError naming the joint
    rec = _Recorder(pd, key, tracker_config)
    period = 1.0 / fps
    pd.simulator.AdvanceTo(0.5 * period)  # sample half a period after each camera tick
    rec.active = track_from == "start"
    rec.frame()
    rec.advance(settle_s)
    push_phase = Phase.PUSH.name.lower()

    def on_step(_):
        if not rec.active and pd.output("phase_name") == push_phase:
            rec.active = True
        rec.frame()

    log = []
    for push in pushes:
        before = truth_now()
        first_frame = len(rec.q)
        entry = dict(joint=push.joint, method=push.method)
        moved_unit, moved = "mm", 0.0
        if push.method in ("arm", "auto"):
            command, _, how = aim_push(
                pd,
                key,
                push.joint,
                distance=push.distance,
                max_force=push.max_force,
                max_turn_deg=push.max_turn_deg,
            )
            if aim_jitter_m > 0:
                side = np.cross([0.0, 0.0, 1.0], command.direction_W)
                command = dataclasses.replace(
                    command,
                    contact_point_W=command.contact_point_W + rng.normal(0.0, aim_jitter_m) * side,
                )
            outcome = execute_push(
                pd, command, timeout=push_timeout_s, step=period, on_step=on_step
            )
            moved_unit, moved = _moved(before, truth_now(), push.joint)
            peak = _peak_excursion(rec, push.joint, first_frame)
            if peak is not None and abs(peak) > abs(moved):
                moved = peak  # e.g. a screen that springs back after the push
            entry.update(
                used=f"arm-{how}",
                phase=outcome.phase,
                status=outcome.status,
                contact_W=[round(float(v), 4) for v in command.contact_point_W],
                direction_W=[round(float(v), 3) for v in command.direction_W],
            )
        need = push.min_motion[0] if moved_unit == "deg" else push.min_motion[1]
        if push.method == "force" or (push.method == "auto" and abs(moved) < need):
            now = truth_now()
            joint = now.joint(push.joint)
            child = now.body(joint.child)
            points = link_points_W(pd.station, pd.plant_context, child.name)
            d, p = push_direction(joint, child, points)
            if not rec.active:
                rec.active = True
                rec.frame()
                rec.advance(settle_s)
            _apply_force(pd, child.name, p, push.force_n * d)
            rec.advance(push.duration_s)
            _apply_force(pd, child.name, p, None)
            rec.advance(settle_s)
            entry["used"] = (entry.get("used", "") + " force").strip()
            moved_unit, moved = _moved(before, truth_now(), push.joint)
        entry["moved"] = f"{moved:+.1f} {moved_unit}"
        log.append(entry)
        if progress is not None:
            progress(f"{obj.name}: {entry}")
    rec.advance(settle_s)
    if not rec.labels:
        raise ValueError("no frame was recorded")
    tracks, true_label, label_track = _feature_labels(rec.core, rec.labels, rec.object_labels)
    poses = np.stack(rec.poses, axis=1)
    joint_q = np.stack(rec.q, axis=1) if rec.joints else np.zeros((0, tracks.num_frames))
    return Recording(
        object_name=str(object_name_or_path),
        tracks=tracks,
        true_label=true_label,
        label_track=label_track,
        body_names=tuple(b.name() for b in rec.bodies),
        body_indices=rec.object_labels.astype(np.int64),
        body_fixed=np.array([truth0.body(b.name()).fixed_to_world for b in rec.bodies]),
        body_poses=poses,
        joint_names=tuple(j.name() for j in rec.joints),
        joint_q=joint_q,
        truth=truth0,
        truth_final=truth_now(),
        pushes=tuple(log),
        sim_time_s=float(pd.context.get_time()),
        wall_time_s=time.perf_counter() - wall0,
    )


def load_or_record(
    object_name: str,
    *,
    cache_dir: str | Path = DEFAULT_CACHE_DIR,
    refresh: bool = False,
    tag: str = "",
    **kwargs,
) -> Recording:
    """The cached recording of ``object_name``, recorded (and saved) when missing.

    Args:
        object_name: a catalog name.
        cache_dir: the cache folder.
        refresh: record again even when a cached file exists.
        tag: appended to the file name (e.g. the image size), to keep variants apart.
        **kwargs: passed to :func:`record_interaction`.

    Returns:
        The recording.
    """
    stem = Path(str(object_name)).stem + (f"_{tag}" if tag else "")
    path = Path(cache_dir) / f"{stem}.npz"
    if path.is_file() and not refresh:
        return Recording.load(path)
    recording = record_interaction(object_name, **kwargs)
    recording.save(path)
    return recording
