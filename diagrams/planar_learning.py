"""The fast learning environment: planar chains in Drake, perceived by the planar skill.

One trial (thesis 11.4.1): a planar chain from a spec such as ``"PRPRPRP"`` is
laid on the table at a random orientation and configuration; each push is one
of the six primitives on a *perceived* link (its features back-projected from
the image onto the table plane: monocular perception, no ground truth used to
act), simulated by :class:`~diagrams.planar_world.PlanarWorld`; the tracks of
all pushes so far form the evidence the planar skill analyses. The external
observer of the thesis compares the perceived structure with the true one.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import networkx as nx
import numpy as np
from networkx.algorithms import isomorphism

from diagrams.planar_world import PlanarWorld, PlanarWorldConfig
from learning.relational_state import JOINT_LABELS, state_from_model
from perception.camera_geometry import backproject_to_plane
from perception.evidence import FeatureTracks, KinematicModel
from perception.planar import PlanarConfig, analyze_planar
from perception.synthetic import SyntheticMotion, generate, planar_chain_scene, top_down_camera
from planning.push_primitives import PushPrimitiveConfig, push_primitive

__all__ = ["PlanarChainEnvironment", "PlanarEnvironmentConfig", "structure_matches"]


@dataclass(frozen=True, kw_only=True)
class PlanarEnvironmentConfig:
    """Parameters of the fast learning environment.

    Attributes:
        link_length, link_width: chain link plate size, m.
        features_per_link: tracked points per link.
        initial_spread: the initial joint coordinates are uniform in
            +-spread * limit (a random configuration per trial).
        camera_height: least height of the overhead camera above the chain's base, m
            (raised until the chain's whole reach is in view).
        world: physics and observation parameters.
        perception: planar-skill parameters (thesis defaults).
        feature_height: height of the features above the table, m (the plane
            the image points are back-projected to).
    """

    link_length: float = 0.06
    link_width: float = 0.025
    features_per_link: int = 50
    initial_spread: float = 0.3
    camera_height: float = 0.8
    world: PlanarWorldConfig = field(default_factory=PlanarWorldConfig)
    perception: PlanarConfig = field(default_factory=PlanarConfig)
    feature_height: float = 0.01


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
            j = replace(j, axis=d / np.linalg.norm(d))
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


def structure_matches(model: KinematicModel, spec: str) -> bool:
    """The external observer: is ``model`` the chain ``spec`` (links and joint types)?"""
    if not model.ok:
        return False
    state = state_from_model(model)
    perceived = state.graph  # the fixed base link is the background link
    true = _labelled_graph(
        [
            (k, k + 1, JOINT_LABELS["revolute" if c == "R" else "prismatic"])
            for k, c in enumerate(spec)
        ],
        range(len(spec) + 1),
    )
    gm = isomorphism.GraphMatcher(perceived, true, edge_match=lambda x, y: x["joint"] == y["joint"])
    return gm.is_isomorphic()


class PlanarChainEnvironment:
    """A planar chain to discover, for :func:`learning.experiments.run_trial`.

    Args:
        spec: the chain, e.g. "RPRPR".
        config: environment parameters.
    """

    def __init__(self, spec: str, *, config: PlanarEnvironmentConfig = PlanarEnvironmentConfig()):
        if not spec or set(spec.upper()) - {"R", "P"}:
            raise ValueError(f"spec: expected a non-empty string of 'R' and 'P', got {spec!r}")
        self.spec = spec.upper()
        self.config = config
        self.world: PlanarWorld | None = None
        self.tracks: FeatureTracks | None = None
        self._motion: SyntheticMotion | None = None
        self._primitive = PushPrimitiveConfig()

    def reset(self, rng: np.random.Generator) -> KinematicModel:
        cfg = self.config
        scene = planar_chain_scene(
            self.spec,
            rng,
            link_length=cfg.link_length,
            link_width=cfg.link_width,
            features_per_link=cfg.features_per_link,
            moving_base=False,
        )
        # The overhead camera is placed over the fixed base so that the whole reach of
        # the chain stays in view (camera set-up, not perception).
        base = scene.bodies[0].points_W.mean(axis=0)
        reach = max(np.linalg.norm(b.points_W - base, axis=1).max() for b in scene.bodies)
        reach += cfg.world.prismatic_limit * self.spec.count("P") + cfg.link_width
        half_fov = np.radians(45.0) / 2.0
        height = max(cfg.camera_height, reach / np.tan(half_fov))
        camera = top_down_camera(center_W=(base[0], base[1], 0.0), height_m=height)
        self.world = PlanarWorld(scene, camera, rng, config=cfg.world)
        limits = {"R": cfg.world.revolute_limit, "P": cfg.world.prismatic_limit}
        self.world.set_joint_positions(
            {
                f"joint{k}": float(rng.uniform(-1, 1) * cfg.initial_spread * limits[c])
                for k, c in enumerate(self.spec)
            }
        )
        # A still observation: everything is one body until something moves.
        self._rng = rng
        self._motion = self.world.still()
        self._noise = np.zeros((0, 0, 2))
        self._lost_from = None
        self._observe()
        return self._perceive()

    def _perceive(self) -> KinematicModel:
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
                    f"chain ({n} of {total} features in view)"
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
        return structure_matches(model, self.spec)
