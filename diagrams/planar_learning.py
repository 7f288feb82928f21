"""The fast learning environment: planar chains in Drake, perceived by the planar skill.

One trial (thesis 11.4.1): a planar chain from a spec such as ``"PRPRPRP"`` is
laid on the table at a random orientation and configuration; each push is one
of the six primitives on a *perceived* link (its features back-projected from
the image onto the table plane: monocular perception, no ground truth used to
act), simulated by :class:`~diagrams.planar_world.PlanarWorld`; the tracks of
all pushes so far form the evidence the planar skill analyses. The external
observer of the thesis compares the perceived structure with the true one.

The environment is generic over the object: :class:`PlanarSceneEnvironment`
takes a scene factory and the true structure (edges between scene bodies with
R/P labels), optional latches and per-joint damping. :class:`PlanarChainEnvironment`
is the thesis's chain; :func:`latched_door_environment` is a test object with a
delayed reward: a door that swings only once a bolt has been slid far enough,
farther than one push slides it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import networkx as nx
import numpy as np
from networkx.algorithms import isomorphism

from diagrams.planar_world import PlanarWorld, PlanarWorldConfig
from learning.relational_state import state_from_model
from perception.camera_geometry import backproject_to_plane
from perception.evidence import FeatureTracks, KinematicModel
from perception.planar import IncrementalPlanar, PlanarConfig, analyze_planar
from perception.synthetic import (
    SyntheticBody,
    SyntheticJoint,
    SyntheticMotion,
    SyntheticScene,
    generate,
    planar_chain_scene,
    plane_points,
    top_down_camera,
)
from planning.push_primitives import PushPrimitiveConfig, push_primitive

__all__ = [
    "LATCHED_DOOR_STRUCTURE",
    "LatchedDoorConfig",
    "PlanarChainEnvironment",
    "PlanarEnvironmentConfig",
    "PlanarSceneEnvironment",
    "latched_door_environment",
    "latched_door_scene",
    "structure_matches",
    "structure_matches_edges",
]


@dataclass(frozen=True, kw_only=True)
class PlanarEnvironmentConfig:
    """Parameters of the fast learning environment.

    Attributes:
        link_length, link_width: chain link plate size, m.
        features_per_link: tracked points per link (25: 200-250 features on
            the thesis's 8-10 link chains; the planar skill's spectral clustering
            costs the cube of the feature count, and 50 per link made a push
            3.5 times slower without changing what is discovered).
        initial_spread: the initial joint coordinates are uniform in
            +-spread * limit (a random configuration per trial).
        camera_height: least height of the overhead camera above the chain's base, m
            (raised until the chain's whole reach is in view).
        world: physics and observation parameters.
        perception: planar-skill parameters (thesis defaults).
        feature_height: height of the features above the table, m (the plane
            the image points are back-projected to).
        incremental: perceive with :class:`~perception.planar.IncrementalPlanar`
            (bodies persist and only split, joint evidence accumulated over the
            trial) instead of :func:`~perception.planar.analyze_planar` of every
            frame of the trial after each push (whose structure flickers between
            pushes). Off by default: on 12 random-planner PRPRPRP trials (seed 0)
            it needed more pushes (26.5 mean, 3 capped at 40) than the whole-trial
            analysis (19.7, 2 capped): a joint that turned too little to split two
            links keeps them one body for good, where the re-clustering may split
            them by chance (see
            benchmarks/results/learning.md).
    """

    link_length: float = 0.06
    link_width: float = 0.025
    features_per_link: int = 25
    initial_spread: float = 0.3
    camera_height: float = 0.8
    world: PlanarWorldConfig = field(default_factory=PlanarWorldConfig)
    perception: PlanarConfig = field(default_factory=PlanarConfig)
    feature_height: float = 0.01
    incremental: bool = False


def _concatenate(a: SyntheticMotion | None, b: SyntheticMotion) -> SyntheticMotion:
    """Appends the frames of ``b`` to ``a`` (dropping b's first frame when it repeats
    a's last instant)."""
    if a is None:
        return b
    start = 1 if b.t[0] <= a.t[-1] + 1e-12 else 0

    def cat(x, y):
        return np.concatenate([x, y[start:]], axis=0)

    return SyntheticMotion(
        t=cat(a.t, b.t),
        q={k: cat(a.q[k], b.q[k]) for k in a.q},
        poses={k: cat(a.poses[k], b.poses[k]) for k in a.poses},
    )


def model_on_plane(model: KinematicModel, camera, offset: float) -> KinematicModel:
    """The image-plane model of the planar skill, back-projected onto the table.

    Body points (u, v) become world points on the plane z = ``offset``; a
    revolute joint's point is back-projected and its axis is the table normal;
    a prismatic axis is the back-projected direction. Frame "world", metric.
    """

    def bp(uv):
        return backproject_to_plane(camera.K, camera.X_WC, np.asarray(uv)[..., :2], offset=offset)

    bodies = []
    for b in model.bodies:
        p = bp(b.points)
        keep = np.all(np.isfinite(p), axis=1)
        bodies.append(replace(b, points=p[keep], feature_ids=b.feature_ids[keep]))
    joints = []
    for j in model.joints:
        if j.type == "revolute":
            j = replace(j, point=bp(j.point), axis=np.array([0.0, 0.0, 1.0]))
        elif j.type == "prismatic":
            base = (
                np.array(j.point[:2]) if np.all(np.isfinite(j.point)) else np.array(camera.K[:2, 2])
            )
            d = bp(base + 20.0 * np.asarray(j.axis[:2])) - bp(base)
            d[2] = 0.0
            # The image-plane coordinate (pixels) in metres on the plane.
            metres_per_px = float(np.linalg.norm(d)) / 20.0
            j = replace(
                j,
                axis=d / np.linalg.norm(d),
                q_range=np.asarray(j.q_range) * metres_per_px,
                q=None if j.q is None else np.asarray(j.q) * metres_per_px,
            )
        joints.append(j)
    return replace(
        model, bodies=tuple(bodies), joints=tuple(joints), frame="world", scale_known=True
    )


def _labelled_graph(edges, nodes) -> nx.Graph:
    g = nx.Graph()
    g.add_nodes_from(nodes)
    for a, b, label in edges:
        g.add_edge(a, b, joint=label)
    return g


def structure_matches_edges(
    model: KinematicModel, edges: Sequence[tuple[int, int, str]], *, num_links: int | None = None
) -> bool:
    """The external observer: does ``model`` have exactly the structure ``edges``?

    Args:
        model: the perceived model.
        edges: the true joints as (body, body, label) with label "R" or "P".
        num_links: how many links the object has (default: the bodies the edges name).

    Raises:
        ValueError: for a label other than R or P.
    """
    for k, (_, _, label) in enumerate(edges):
        if label not in ("R", "P"):
            raise ValueError(f"edges[{k}]: expected a label 'R' or 'P', got {label!r}")
    if not model.ok:
        return False
    state = state_from_model(model)
    perceived = state.graph  # the fixed base link is the background link
    nodes = sorted({n for a, b, _ in edges for n in (a, b)})
    if num_links is not None:
        nodes = range(num_links)
    true = _labelled_graph(edges, nodes)
    gm = isomorphism.GraphMatcher(perceived, true, edge_match=lambda x, y: x["joint"] == y["joint"])
    return gm.is_isomorphic()


def _chain_edges(spec: str) -> list[tuple[int, int, str]]:
    return [(k, k + 1, c) for k, c in enumerate(spec.upper())]


def structure_matches(model: KinematicModel, spec: str) -> bool:
    """The external observer: is ``model`` the chain ``spec`` (links and joint types)?"""
    return structure_matches_edges(model, _chain_edges(spec), num_links=len(spec) + 1)


class PlanarSceneEnvironment:
    """A planar object to discover, for :func:`learning.experiments.run_trial`.

    Args:
        make_scene: ``make_scene(rng)`` -> a planar ``SyntheticScene`` (a new
            instance per trial); bodies that are no joint's child are fixed.
        structure: the true joints as (scene body, scene body, "R" | "P"), the
            external observer's reference.
        config: environment parameters.
        latches: passed to :class:`~diagrams.planar_world.PlanarWorld` (locked
            joint -> (key joint, threshold)).
        joint_damping: passed to :class:`~diagrams.planar_world.PlanarWorld`.

    Raises:
        ValueError: for an empty structure or a label other than R or P.
    """

    def __init__(
        self,
        make_scene: Callable[[np.random.Generator], SyntheticScene],
        structure: Sequence[tuple[int, int, str]],
        *,
        config: PlanarEnvironmentConfig = PlanarEnvironmentConfig(),
        latches: Mapping[str, tuple[str, float]] | None = None,
        joint_damping: Mapping[str, float] | None = None,
    ):
        structure = [(int(a), int(b), str(label)) for a, b, label in structure]
        if not structure:
            raise ValueError("structure: expected at least one joint, got none")
        for k, (_, _, label) in enumerate(structure):
            if label not in ("R", "P"):
                raise ValueError(f"structure[{k}]: expected a label 'R' or 'P', got {label!r}")
        self.make_scene = make_scene
        self.structure = tuple(structure)
        self.latches = dict(latches or {})
        self.joint_damping = dict(joint_damping or {})
        self.config = config
        self.world: PlanarWorld | None = None
        self.tracks: FeatureTracks | None = None
        self._motion: SyntheticMotion | None = None
        self._primitive = PushPrimitiveConfig()

    def _camera_center(self, scene: SyntheticScene) -> np.ndarray:
        """Where the overhead camera looks: the centroid of the scene's points."""
        return np.vstack([b.points_W for b in scene.bodies]).mean(axis=0)

    def _reach(self, scene: SyntheticScene, base: np.ndarray) -> float:
        """How far from ``base`` a point of the scene can get (as built), m."""
        return float(max(np.linalg.norm(b.points_W - base, axis=1).max() for b in scene.bodies))

    def reset(self, rng: np.random.Generator) -> KinematicModel:
        cfg = self.config
        scene = self.make_scene(rng)
        # The overhead camera is placed over the object so that its whole reach
        # stays in view (camera set-up, not perception).
        base = self._camera_center(scene)
        reach = self._reach(scene, base)
        num_p = sum(j.type == "prismatic" for j in scene.joints)
        reach += cfg.world.prismatic_limit * num_p + cfg.link_width
        half_fov = np.radians(45.0) / 2.0
        height = max(cfg.camera_height, reach / np.tan(half_fov))
        camera = top_down_camera(center_W=(base[0], base[1], 0.0), height_m=height)
        self.world = PlanarWorld(
            scene,
            camera,
            rng,
            config=cfg.world,
            latches=self.latches,
            joint_damping=self.joint_damping,
        )
        limits = {"revolute": cfg.world.revolute_limit, "prismatic": cfg.world.prismatic_limit}
        self.world.set_joint_positions(
            {
                j.name: float(rng.uniform(-1, 1) * cfg.initial_spread * limits[j.type])
                for j in scene.joints
                if j.type in limits
            }
        )
        # A still observation: everything is one body until something moves.
        self._rng = rng
        self._analyzer = IncrementalPlanar(config=cfg.perception)
        self._motion = self.world.still()
        self._noise = np.zeros((0, 0, 2))
        self._lost_from = None
        self._observe()
        return self._perceive()

    def _perceive(self) -> KinematicModel:
        if self.config.incremental:
            model = self._analyzer.update(self.tracks).model
        else:
            model = analyze_planar(self.tracks, config=self.config.perception).model
        if not model.ok:
            return model
        return model_on_plane(model, self.world.camera, self.config.feature_height)

    def _observe(self) -> None:
        """Tracks of the whole trial so far.

        The noise-free image positions come from the simulated motion; the pixel
        noise of a frame and the frame a feature is lost from are drawn once and
        kept, so every push extends the same tracks (a lost feature stays lost).
        """
        world = self.config.world
        clean = generate(
            self.world.scene,
            self._motion,
            self.world.camera,
            self._rng,
            noise_px=0.0,
            with_xyz=False,
        ).tracks
        n, T = clean.uv.shape[:2]
        if self._lost_from is None:
            total = sum(len(b.points_W) for b in self.world.scene.bodies)
            if n != total:
                raise ValueError(
                    f"camera_height: {self.config.camera_height} m does not show the whole "
                    f"object ({n} of {total} features in view)"
                )
            self._lost_from = np.full(n, np.iinfo(np.int64).max)
        new = T - self._noise.shape[1]
        if new > 0:
            self._noise = np.concatenate(
                [self._noise.reshape(n, -1, 2), self._rng.normal(0, world.noise_px, (n, new, 2))],
                axis=1,
            )
            # Each push loses a share of the features still tracked.
            alive = np.flatnonzero(self._lost_from > T)
            lose = self._rng.random(alive.size) < world.lost_fraction
            self._lost_from[alive[lose]] = self._rng.integers(T - new, T, size=lose.sum())
        frames = np.arange(T)
        valid = clean.valid & (frames[None, :] < self._lost_from[:, None])
        uv = np.where(valid[..., None], clean.uv + self._noise, np.nan)
        self.tracks = replace(clean, uv=uv, valid=valid)

    def link_points_W(self, model: KinematicModel, link: int) -> np.ndarray:
        """A perceived link's features where the image shows them now (the model's
        points are those of the first frame), back-projected on the table plane,
        world frame: monocular perception, no ground truth."""
        body = model.body(link)
        rows = np.flatnonzero(np.isin(self.tracks.ids, body.feature_ids))
        uv = np.full((len(rows), 2), np.nan)
        for k, r in enumerate(rows):
            seen = np.flatnonzero(self.tracks.valid[r])
            if seen.size:
                uv[k] = self.tracks.uv[r, seen[-1]]
        camera = self.world.camera
        return backproject_to_plane(camera.K, camera.X_WC, uv, offset=self.config.feature_height)

    def push(self, model: KinematicModel, link: int, action: str) -> KinematicModel:
        points = self.link_points_W(model, link)
        points = points[np.all(np.isfinite(points), axis=1)]
        command = push_primitive(points, action, link=link, config=self._primitive)
        segment = self.world.push(command.contact_point_W, command.direction_W)
        self._motion = _concatenate(self._motion, segment)
        self._observe()
        return self._perceive()

    def solved(self, model: KinematicModel) -> bool:
        """The external observer: is the perceived structure the true one?"""
        return structure_matches_edges(model, self.structure)


class PlanarChainEnvironment(PlanarSceneEnvironment):
    """A planar chain to discover, for :func:`learning.experiments.run_trial`.

    Args:
        spec: the chain, e.g. "RPRPR".
        config: environment parameters.
    """

    def __init__(self, spec: str, *, config: PlanarEnvironmentConfig = PlanarEnvironmentConfig()):
        if not spec or set(spec.upper()) - {"R", "P"}:
            raise ValueError(f"spec: expected a non-empty string of 'R' and 'P', got {spec!r}")
        self.spec = spec.upper()
        super().__init__(self._scene, _chain_edges(self.spec), config=config)

    def _scene(self, rng: np.random.Generator) -> SyntheticScene:
        cfg = self.config
        return planar_chain_scene(
            self.spec,
            rng,
            link_length=cfg.link_length,
            link_width=cfg.link_width,
            features_per_link=cfg.features_per_link,
            moving_base=False,
        )

    def _camera_center(self, scene: SyntheticScene) -> np.ndarray:
        """Over the fixed base link."""
        return scene.bodies[0].points_W.mean(axis=0)

    def _reach(self, scene: SyntheticScene, base: np.ndarray) -> float:
        """The chain stretched out: a point is at most the links' lengths from the
        base, wherever the revolute joints turn (the scene's bend is only one
        configuration)."""
        built = super()._reach(scene, base)
        return max(built, (len(self.spec) + 1) * self.config.link_length)

    def solved(self, model: KinematicModel) -> bool:
        return structure_matches(model, self.spec)


# --------------------------------------------------------------------------- a latched door


#: The latched door's true structure over its scene bodies (0 frame, 1 door, 2 bolt).
LATCHED_DOOR_STRUCTURE = ((0, 1, "R"), (0, 2, "P"))


@dataclass(frozen=True, kw_only=True)
class LatchedDoorConfig:
    """The latched door: a fixed frame, a door hinged on it and a bolt sliding on it.

    The door swings only once the bolt has slid ``latch_threshold`` from where
    it started; a push slides the stiff bolt by about 1.4 cm (with the default
    world), so the door needs two bolt pushes the same way first: the first one
    discovers the bolt (a reward), the second one earns nothing by itself and
    only opens the latch (the delayed reward).

    Attributes:
        frame_size: (length, width) of the frame plate, m.
        door_size: (length, width) of the door plate, m; it stands at right
            angles to the frame, hinged at the frame's far end.
        bolt_size: (length, width) of the bolt plate, m; it lies along the
            frame, on the side away from the door, and slides along it.
        gap: clearance between the plates, m.
        features: tracked points on the frame and on the door.
        bolt_features: tracked points on the bolt.
        yaw_range: the object's heading about the table normal is uniform in
            +-yaw_range, rad.
        bolt_damping: the bolt's viscous damping, N*s/m (a stiff bolt: at the
            finger's speed it resists more than the finger's force limit, so the
            force-guided push slides it only part of the finger's travel).
        latch_threshold: how far the bolt must slide from its start before the
            door is free, m.
    """

    frame_size: tuple[float, float] = (0.12, 0.025)
    door_size: tuple[float, float] = (0.10, 0.025)
    bolt_size: tuple[float, float] = (0.045, 0.018)
    gap: float = 0.004
    features: int = 50
    bolt_features: int = 35
    yaw_range: float = 0.4
    bolt_damping: float = 10.0
    latch_threshold: float = 0.02

    def __post_init__(self):
        for name in ("gap", "bolt_damping", "latch_threshold"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a finite positive value, got {value}")
        for name in ("frame_size", "door_size", "bolt_size"):
            size = np.asarray(getattr(self, name), dtype=float)
            if size.shape != (2,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
                raise ValueError(f"{name}: expected (length, width) > 0 in m, got {size}")
        if self.features < 3 or self.bolt_features < 3:
            raise ValueError(
                f"features, bolt_features: expected >= 3, got {self.features}, {self.bolt_features}"
            )


def latched_door_scene(
    rng: np.random.Generator,
    *,
    config: LatchedDoorConfig = LatchedDoorConfig(),
    center_W: tuple[float, float, float] = (0.6, 0.0, 0.0),
) -> SyntheticScene:
    """The latched door as a planar scene tree: body 0 frame (fixed), 1 door, 2 bolt.

    Joints: "hinge" (revolute about the table normal, frame -> door) and
    "bolt" (prismatic along the frame, frame -> bolt). The scene itself has no
    latch: pass ``{"hinge": ("bolt", config.latch_threshold)}`` to the world.

    Args:
        rng: the random generator (feature points, heading).
        config: sizes and feature counts.
        center_W: where the object's centroid lies on the table, m.
    """
    fl, fw = config.frame_size
    dl, dw = config.door_size
    bl, bw = config.bolt_size
    g = config.gap
    frame = plane_points((fl, fw), config.features, rng)[:, :2]
    door = plane_points((dw, dl), config.features, rng)[:, :2] + [
        fl / 2 - dw / 2,
        fw / 2 + g + dl / 2,
    ]
    bolt = plane_points((bl, bw), config.bolt_features, rng)[:, :2] + [
        -fl / 4,
        -(fw / 2 + g + bw / 2),
    ]
    hinge = np.array([fl / 2 - dw / 2, fw / 2 + g / 2])
    yaw = float(rng.uniform(-config.yaw_range, config.yaw_range))
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    parts = [p @ R.T for p in (frame, door, bolt)]
    shift = np.asarray(center_W, dtype=float)[:2] - np.concatenate(parts).mean(axis=0)
    names = ("frame", "door", "bolt")
    colors = ((200, 60, 60), (60, 180, 60), (60, 60, 200))
    bodies = [
        SyntheticBody(
            name=names[i],
            points_W=np.hstack([p + shift, np.full((len(p), 1), 0.01 + 0.001 * i)]),
            color=colors[i],
        )
        for i, p in enumerate(parts)
    ]
    joints = [
        SyntheticJoint(
            name="hinge",
            type="revolute",
            parent=0,
            child=1,
            point_W=np.append(R @ hinge + shift, 0.01),
        ),
        SyntheticJoint(
            name="bolt", type="prismatic", parent=0, child=2, axis_W=np.append(R[:, 0], 0.0)
        ),
    ]
    return SyntheticScene(bodies=tuple(bodies), joints=tuple(joints), planar=True)


def latched_door_environment(
    *,
    door: LatchedDoorConfig = LatchedDoorConfig(),
    config: PlanarEnvironmentConfig = PlanarEnvironmentConfig(),
) -> PlanarSceneEnvironment:
    """The latched door as a learning environment (the door is latched by the bolt)."""

    def make_scene(rng: np.random.Generator) -> SyntheticScene:
        return latched_door_scene(rng, config=door)

    return PlanarSceneEnvironment(
        make_scene,
        LATCHED_DOOR_STRUCTURE,
        config=config,
        latches={"hinge": ("bolt", door.latch_threshold)},
        joint_damping={"bolt": door.bolt_damping},
    )
