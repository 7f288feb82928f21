"""A fast simulated world for learning experiments: planar articulated objects in Drake.

The thesis ran its learning experiments (chapter 11) on planar chains in a
physics simulator, perceived by the planar skill. This module is that world:
a :class:`~perception.synthetic.SyntheticScene` (bodies as feature points,
revolute joints about the table normal, prismatic joints in the table plane)
becomes a Drake ``MultibodyPlant`` with the same joints; a push is a force
applied at a point of the body found at the contact point, for a while, in the
table plane; the resulting joint trajectories are seen by a pinhole camera
through :func:`perception.synthetic.generate` (noise, lost features). No arm,
no rendering, no contact: thousands of pushes run in minutes.

Physics (thesis 11.4.1: an ODE world with gravity and friction, the object
lying on the table): every moving link rubs on the table. Gravity is not
simulated as a vertical force (the links cannot leave the table plane); it
enters as the normal force of each link's Coulomb table friction,
``mu * m * g``, which :class:`TableFriction` applies at the link's centroid
against its planar velocity, with a friction moment against its spin (the
plate pressing uniformly on the table: ``mu * m * g`` times the mean distance
of its points from the centroid). The joints themselves are nearly
frictionless (small viscous damping, optional Coulomb friction in
:class:`JointFriction`) and have limits. So a push turns or slides the joint
that is cheapest to move against the table, mostly the joint next to the
pushed link, because moving a joint nearer the base drags every link beyond
it over the table: a push reveals few joints and pushes along a revolute
link or across a prismatic one reveal nothing, as pushing a chain lying on a
table does.

Latches: a joint may be *latched* by a key joint (a door held by a bolt): while
the key joint is less than a threshold away from where it started, the locked
joint's viscous damping is raised by a large factor so that no push of the
world moves it visibly; once the key has moved far enough, the locked joint has
its normal damping again. The damping is a context parameter of the plant that
the discrete solver treats implicitly, so a stiff lock stays stable at the plant's
time step (a huge explicit Coulomb force from :class:`JointFriction` would not).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.multibody.tree import (
    BodyIndex,
    FixedOffsetFrame,
    PlanarJoint,
    PrismaticJoint,
    RevoluteJoint,
    SpatialInertia,
    UnitInertia,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from perception.synthetic import (
    SyntheticCamera,
    SyntheticMotion,
    SyntheticScene,
    SyntheticSequence,
    generate,
)

__all__ = ["FingerStroke", "JointFriction", "PlanarWorld", "PlanarWorldConfig", "TableFriction"]

#: Standard gravity, m/s^2 (the normal force of the table friction).
GRAVITY = 9.81


class JointFriction(LeafSystem):
    """Regularized Coulomb friction on every joint: tau = -tau_max * tanh(v / v_s).

    Drake's joints have viscous damping only; a chain lying on a table also
    sticks, so a push moves only the joints it has enough leverage on.

    Input ``state`` (q, v); output ``tau`` (generalized forces, one per velocity).
    """

    def __init__(self, num_positions: int, tau_max: np.ndarray, v_s: float):
        super().__init__()
        self._nq = num_positions
        self._tau_max = np.asarray(tau_max, dtype=float)
        self._v_s = float(v_s)
        nv = self._tau_max.shape[0]
        self.DeclareVectorInputPort("state", num_positions + nv)
        self.DeclareVectorOutputPort("tau", nv, self._calc)

    def _calc(self, context, output: BasicVector):
        v = self.get_input_port(0).Eval(context)[self._nq :]
        output.SetFromVector(-self._tau_max * np.tanh(v / self._v_s))


@dataclass(frozen=True, kw_only=True)
class FingerStroke:
    """A finger pushing a link: it moves at constant speed along a line in the table plane.

    Attributes:
        body_index: the plant body touched.
        p_BQ: the contact point in that body's frame, m.
        start_W: where the contact point was when the stroke began, world, m.
        direction_W: unit push direction in the table plane.
        t0: time the stroke began, s.
        speed: finger speed, m/s.
        distance: finger travel, m.
        stiffness: finger stiffness along the direction, N/m.
        damping: finger damping along the direction, N*s/m.
        max_force: the finger's largest force, N (a force-guided push: it
            pushes no harder, so a link that resists more stays put).
    """

    body_index: int
    p_BQ: np.ndarray
    start_W: np.ndarray
    direction_W: np.ndarray
    t0: float
    speed: float
    distance: float
    stiffness: float
    damping: float
    max_force: float

    def force(self, t: float, s_contact: float, v_contact: float) -> float:
        """The finger force along the direction (>= 0) when the contact point is
        ``s_contact`` (m) along the line from the start, moving at ``v_contact`` (m/s)."""
        elapsed = t - self.t0
        duration = self.distance / self.speed
        s_finger = self.speed * min(max(elapsed, 0.0), duration)
        v_finger = self.speed if 0.0 <= elapsed < duration else 0.0
        f = self.stiffness * (s_finger - s_contact) + self.damping * (v_finger - v_contact)
        return float(min(max(f, 0.0), self.max_force))


class TableFriction(LeafSystem):
    """Coulomb friction of links lying on the table, plus the pushing finger.

    Each body ``k`` gets, at its centroid ``c_k`` (body frame), the force
    ``-N_k * tanh(|v| / v_s) * v / |v|`` against the centroid's planar velocity
    ``v`` and the moment ``-N_k * r_k * tanh(w_z * r_k / v_s)`` about the table
    normal against its spin ``w_z``, where ``N_k = mu * m_k * g`` and ``r_k``
    is the mean distance of the body's points from its centroid (a plate
    pressing uniformly on the table). ``tanh`` regularizes the sticking
    (sliding speed ``v_s``). The finger (a :class:`FingerStroke`, or None)
    pushes its contact point along its line with a spring-damper that follows
    the finger, never pulling back and never harder than its force limit.

    Inputs ``body_poses`` and ``body_spatial_velocities`` (the plant's
    outputs) and ``push`` (abstract: a :class:`FingerStroke` or None); output
    ``forces``: a list of ``ExternallyAppliedSpatialForce`` for the plant's
    applied spatial force input.
    """

    def __init__(
        self,
        bodies: Mapping[int, tuple[np.ndarray, float, float]],
        v_s: float,
    ):
        """Args:
        bodies: plant body index -> (centroid in the body frame (3,), m;
            normal force N, N; mean radius r, m).
        v_s: regularization speed, m/s.
        """
        super().__init__()
        self._bodies = [
            (int(i), np.asarray(c, dtype=float), float(n), float(r))
            for i, (c, n, r) in bodies.items()
        ]
        self._v_s = float(v_s)
        # The same as plain floats, for the per-step arithmetic.
        self._terms = [(i, tuple(c.tolist()), n, r) for i, c, n, r in self._bodies]
        self._friction = []
        for index, c_B, _, _ in self._bodies:
            force = ExternallyAppliedSpatialForce()
            force.body_index = BodyIndex(index)
            force.p_BoBq_B = c_B
            self._friction.append(force)
        model = AbstractValue.Make([ExternallyAppliedSpatialForce()])
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()])
        )
        self.DeclareAbstractInputPort("push", AbstractValue.Make(None))
        self.DeclareAbstractOutputPort("forces", lambda: model.Clone(), self._calc)

    def _calc(self, context, output) -> None:
        # Called at every plant step: plain floats and one numpy call per pose and
        # velocity keep the Python cost down (the arithmetic is the same as
        # RotationMatrix.multiply and numpy.cross, operation for operation).
        poses = self.get_input_port(0).Eval(context)
        velocities = self.get_input_port(1).Eval(context)
        stroke = (
            self.get_input_port(2).Eval(context)
            if self.get_input_port(2).HasValue(context)
            else None
        )
        forces = []
        if stroke is not None:
            X = poses[stroke.body_index]
            w, v = np.split(velocities[stroke.body_index].get_coeffs(), 2)
            r_W = X.rotation().matrix() @ stroke.p_BQ
            d = stroke.direction_W
            v_Q = v + np.array(
                [
                    w[1] * r_W[2] - w[2] * r_W[1],
                    w[2] * r_W[0] - w[0] * r_W[2],
                    w[0] * r_W[1] - w[1] * r_W[0],
                ]
            )
            s_c = float(d @ (X.translation() + r_W - stroke.start_W))
            f = stroke.force(context.get_time(), s_c, float(d @ v_Q))
            force = ExternallyAppliedSpatialForce()
            force.body_index = BodyIndex(stroke.body_index)
            force.p_BoBq_B = stroke.p_BQ
            force.F_Bq_W = SpatialForce(np.zeros(3), f * d)
            forces.append(force)
        v_s = self._v_s
        for force, (index, c_B, normal, radius) in zip(self._friction, self._terms, strict=True):
            R0, R1 = poses[index].GetAsMatrix34()[:2].tolist()
            cx, cy, cz = c_B
            rx = R0[0] * cx + R0[1] * cy + R0[2] * cz
            ry = R1[0] * cx + R1[1] * cy + R1[2] * cz
            _, _, w_z, v0, v1, _ = velocities[index].get_coeffs().tolist()
            vx, vy = v0 - w_z * ry, v1 + w_z * rx
            speed = math.hypot(vx, vy)
            scale = -normal * math.tanh(speed / v_s) / speed if speed > 0.0 else 0.0
            moment = -normal * radius * math.tanh(w_z * radius / v_s)
            force.F_Bq_W = SpatialForce(np.array([0.0, 0.0, moment, scale * vx, scale * vy, 0.0]))
            forces.append(force)
        output.set_value(forces)


@dataclass(frozen=True, kw_only=True)
class PlanarWorldConfig:
    """Physical and observation parameters of the planar world.

    Attributes:
        link_mass: mass of each moving link, kg (a 6 x 2.5 cm plate of a
            dense plastic or wood, about 1 cm thick).
        table_friction: Coulomb friction coefficient of the links on the table
            (thesis 11.4.1: ODE with gravity and friction; about 0.3 for wood
            or plastic on wood). Each link's normal force is its weight.
        revolute_friction: extra Coulomb friction in revolute joints, N*m (ODE's
            joints have none; 0 by default).
        prismatic_friction: extra Coulomb friction in prismatic joints, N (0 by default).
        friction_velocity: regularization velocity of the friction (rad/s or m/s).
        revolute_damping: viscous damping of revolute joints, N*m*s/rad (small:
            a nearly free joint).
        prismatic_damping: viscous damping of prismatic joints, N*s/m (small: the
            revolute damping felt at a link's length, about 2e-4 / 0.06^2).
        free_damping: extra damping of a free base's planar motion, N*s/m (the
            table friction already holds it; 0 by default).
        revolute_limit: |q| limit of revolute joints, rad.
        prismatic_limit: |q| limit of prismatic joints, m.
        push_force: the finger's largest force, N: a force-guided push (about
            five links' table friction with the defaults), so a push that would
            have to drag many links over the table moves nothing.
        push_distance: how far the finger travels in a push, m (enough for the
            planar skill to see the motion: about 7 px from 1.2 m above).
        push_speed: finger speed, m/s (slow: the push is quasi-static, the
            chain moves the way that resists least, not by its inertia).
        finger_stiffness: finger stiffness along the push, N/m.
        finger_damping: finger damping along the push, N*s/m.
        settle_duration: simulated time after the push before the next one, s.
        frames_per_push: camera frames recorded per push (evenly spaced).
        time_step: discrete plant step, s.
        noise_px: pixel noise of the observed tracks, px.
        lost_fraction: share of features lost during a push.
        latched_damping_factor: a latched joint's viscous damping is its normal
            damping times this factor while its latch holds.
    """

    link_mass: float = 0.02
    table_friction: float = 0.3
    revolute_friction: float = 0.0
    prismatic_friction: float = 0.0
    friction_velocity: float = 0.02
    revolute_damping: float = 2e-4
    prismatic_damping: float = 0.05
    free_damping: float = 0.0
    revolute_limit: float = 0.8
    prismatic_limit: float = 0.04
    push_force: float = 0.3
    push_distance: float = 0.03
    push_speed: float = 0.05
    finger_stiffness: float = 100.0
    finger_damping: float = 1.0
    settle_duration: float = 0.1
    frames_per_push: int = 8
    time_step: float = 2e-3
    noise_px: float = 0.5
    lost_fraction: float = 0.01
    latched_damping_factor: float = 1e5

    @property
    def push_duration(self) -> float:
        """How long the finger moves, s."""
        return self.push_distance / self.push_speed

    def __post_init__(self):
        for name in (
            "latched_damping_factor",
            "link_mass",
            "push_force",
            "push_distance",
            "push_speed",
            "finger_stiffness",
            "time_step",
            "revolute_limit",
            "prismatic_limit",
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a finite positive value, got {value}")
        for name in (
            "table_friction",
            "revolute_friction",
            "prismatic_friction",
            "revolute_damping",
            "prismatic_damping",
            "free_damping",
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name}: expected a finite value >= 0, got {value}")
        if not np.isfinite(self.finger_damping) or self.finger_damping < 0:
            raise ValueError(
                f"finger_damping: expected a finite value >= 0, got {self.finger_damping}"
            )
        if not np.isfinite(self.friction_velocity) or self.friction_velocity <= 0:
            raise ValueError(
                f"friction_velocity: expected a finite positive value, got {self.friction_velocity}"
            )
        if self.frames_per_push < 2:
            raise ValueError(f"frames_per_push: expected >= 2, got {self.frames_per_push}")


class PlanarWorld:
    """A planar scene simulated in Drake and observed as feature tracks.

    Args:
        scene: a planar synthetic scene (``scene.planar`` True); static bodies
            stay put, "free" joints become planar joints in the table plane.
        camera: the camera that observes the scene.
        rng: random generator for observation noise and lost features.
        config: physical and observation parameters.
        latches: locked joint name -> (key joint name, threshold): the locked
            joint (revolute or prismatic) cannot move while the key joint
            (revolute or prismatic) is less than ``threshold`` (rad or m) away
            from its reference, the coordinate it had when the world was built
            or when :meth:`set_joint_positions` last ran.

    Raises:
        ValueError: for a scene that is not planar, or a latch that names a joint
            the scene does not have, a free joint, a locked joint as its own key,
            or a non-positive threshold.
        joint_damping: joint name -> viscous damping (N*m*s/rad or N*s/m) that
            replaces the config's for that joint (a stiff bolt, say).
    """

    def __init__(
        self,
        scene: SyntheticScene,
        camera: SyntheticCamera,
        rng: np.random.Generator,
        *,
        config: PlanarWorldConfig = PlanarWorldConfig(),
        latches: Mapping[str, tuple[str, float]] | None = None,
        joint_damping: Mapping[str, float] | None = None,
    ):
        if not scene.planar:
            raise ValueError("scene: expected a planar scene (scene.planar is False)")
        self._damping = dict(joint_damping or {})
        names = {j.name for j in scene.joints if j.type in ("revolute", "prismatic")}
        for name, value in self._damping.items():
            if name not in names:
                raise ValueError(
                    f"joint_damping: no revolute or prismatic joint {name!r} "
                    f"(joints: {sorted(names)})"
                )
            if not np.isfinite(value) or value < 0:
                raise ValueError(
                    f"joint_damping[{name!r}]: expected a finite value >= 0, got {value}"
                )
        self.scene = scene
        self.camera = camera
        self.config = config
        self._rng = rng
        self._plant, self._joints, self._bodies = self._build()
        self.latches = self._check_latches(latches or {})
        self._diagram = self._add_friction()
        self._simulator = Simulator(self._diagram)
        self._simulator.Initialize()
        self._context = self._plant.GetMyMutableContextFromRoot(
            self._simulator.get_mutable_context()
        )
        self._latch_reference = {}
        self._reset_latches()
        self.pushes = 0

    def _check_latches(self, latches) -> dict[str, tuple[str, float]]:
        movable = sorted(n for n, j in self._joints.items() if not isinstance(j, PlanarJoint))
        out = {}
        for locked, value in latches.items():
            try:
                key, threshold = value
                threshold = float(threshold)
            except (TypeError, ValueError) as e:
                raise ValueError(
                    f"latches[{locked!r}]: expected (key joint, threshold), got {value!r}"
                ) from e
            for name in (locked, key):
                if name not in movable:
                    raise ValueError(
                        f"latches[{locked!r}]: no revolute or prismatic joint {name!r} "
                        f"(joints: {movable})"
                    )
            if key == locked:
                raise ValueError(f"latches[{locked!r}]: a joint cannot be its own key")
            if not np.isfinite(threshold) or threshold <= 0:
                raise ValueError(
                    f"latches[{locked!r}]: expected a finite positive threshold, got {threshold}"
                )
            out[str(locked)] = (str(key), threshold)
        return out

    def _reset_latches(self) -> None:
        """Takes the key joints' current coordinates as their references and re-locks."""
        q = self.joint_positions()
        self._latch_reference = {key: q[key] for key, _ in self.latches.values()}
        self._apply_latches()

    def latched(self) -> dict[str, bool]:
        """Whether each latched joint is locked now (locked joint name -> locked)."""
        q = self.joint_positions()
        return {
            locked: abs(q[key] - self._latch_reference[key]) < threshold
            for locked, (key, threshold) in self.latches.items()
        }

    def _apply_latches(self) -> None:
        for locked, is_locked in self.latched().items():
            joint = self._joints[locked]
            factor = self.config.latched_damping_factor if is_locked else 1.0
            joint.SetDampingVector(self._context, joint.default_damping_vector() * factor)

    # -- model --------------------------------------------------------------------------------
    def _build(self):
        cfg = self.config
        plant = MultibodyPlant(time_step=cfg.time_step)
        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
        bodies = {}
        for i, b in enumerate(self.scene.bodies):
            if b.static:
                continue
            com = b.points_W.mean(axis=0)
            extent = np.ptp(b.points_W, axis=0) + 1e-3
            unit = UnitInertia.SolidBox(*extent)
            inertia = SpatialInertia(cfg.link_mass, com, unit.ShiftFromCenterOfMass(-com))
            bodies[i] = plant.AddRigidBody(f"body{i}", inertia)
        joints = {}
        for j in self.scene.joints:
            child = bodies[j.child]
            if j.type == "free":
                joint = plant.AddJoint(
                    PlanarJoint(
                        j.name,
                        plant.world_frame(),
                        child.body_frame(),
                        damping=[cfg.free_damping, cfg.free_damping, cfg.free_damping * 0.01],
                    )
                )
                joints[j.name] = joint
                continue
            parent = plant.world_body() if j.parent < 0 else bodies.get(j.parent)
            if parent is None:
                parent = plant.world_body()
            if j.type == "revolute":
                X = RigidTransform(j.point_W)
                frame_p = plant.AddFrame(FixedOffsetFrame(f"{j.name}_F", parent.body_frame(), X))
                frame_c = plant.AddFrame(FixedOffsetFrame(f"{j.name}_M", child.body_frame(), X))
                joint = plant.AddJoint(
                    RevoluteJoint(
                        j.name,
                        frame_p,
                        frame_c,
                        j.axis_W,
                        damping=self._damping.get(j.name, cfg.revolute_damping),
                    )
                )
                joint.set_position_limits([-cfg.revolute_limit], [cfg.revolute_limit])
            elif j.type == "prismatic":
                joint = plant.AddJoint(
                    PrismaticJoint(
                        j.name,
                        parent.body_frame(),
                        child.body_frame(),
                        j.axis_W,
                        damping=self._damping.get(j.name, cfg.prismatic_damping),
                    )
                )
                joint.set_position_limits([-cfg.prismatic_limit], [cfg.prismatic_limit])
            else:  # rigid
                plant.WeldFrames(parent.body_frame(), child.body_frame())
                continue
            joints[j.name] = joint
        for i, body in bodies.items():
            if not any(j.child == i for j in self.scene.joints):
                plant.WeldFrames(plant.world_frame(), body.body_frame())
        plant.Finalize()
        return plant, joints, bodies

    def _add_friction(self):
        cfg = self.config
        plant = self._plant
        builder = DiagramBuilder()
        builder.AddSystem(plant)
        tau_max = np.zeros(plant.num_velocities())
        for joint in self._joints.values():
            start = joint.velocity_start()
            if isinstance(joint, RevoluteJoint):
                tau_max[start] = cfg.revolute_friction
            elif isinstance(joint, PrismaticJoint):
                tau_max[start] = cfg.prismatic_friction
        if np.any(tau_max > 0):
            friction = builder.AddSystem(
                JointFriction(plant.num_positions(), tau_max, cfg.friction_velocity)
            )
            builder.Connect(plant.get_state_output_port(), friction.get_input_port(0))
            builder.Connect(
                friction.get_output_port(0), plant.get_applied_generalized_force_input_port()
            )
        normal = cfg.table_friction * cfg.link_mass * GRAVITY
        table = {}
        for i, body in self._bodies.items():
            points = self.scene.bodies[i].points_W
            c = points.mean(axis=0)  # Body frames coincide with the world at q = 0.
            radius = float(np.mean(np.linalg.norm(points[:, :2] - c[:2], axis=1)))
            table[int(body.index())] = (c, normal, radius)
        table_friction = builder.AddSystem(TableFriction(table, cfg.friction_velocity))
        builder.Connect(plant.get_body_poses_output_port(), table_friction.get_input_port(0))
        builder.Connect(
            plant.get_body_spatial_velocities_output_port(), table_friction.get_input_port(1)
        )
        builder.Connect(
            table_friction.get_output_port(0), plant.get_applied_spatial_force_input_port()
        )
        builder.ExportInput(table_friction.get_input_port(2), "push")
        return builder.Build()

    # -- queries ------------------------------------------------------------------------------
    @property
    def num_pushes(self) -> int:
        return self.pushes

    def body_at(self, point_W: np.ndarray) -> int:
        """Index of the movable body whose current points lie nearest ``point_W``.

        This is physics, not perception: the simulator knows what the finger hits.
        """
        best, best_d = -1, np.inf
        for i, body in self._bodies.items():
            X = self._plant.EvalBodyPoseInWorld(self._context, body).GetAsMatrix4()
            pts = self.scene.bodies[i].points_W @ X[:3, :3].T + X[:3, 3]
            d = float(np.min(np.linalg.norm(pts[:, :2] - np.asarray(point_W)[:2], axis=1)))
            if d < best_d:
                best, best_d = i, d
        return best

    def joint_positions(self) -> dict[str, float]:
        """Current joint coordinates (revolute rad, prismatic m) by joint name."""
        out = {}
        for name, joint in self._joints.items():
            if isinstance(joint, PlanarJoint):
                continue
            if isinstance(joint, PrismaticJoint):
                out[name] = float(joint.get_translation(self._context))
            else:
                out[name] = float(joint.get_angle(self._context))
        return out

    def set_joint_positions(self, q: dict[str, float]) -> None:
        """Sets revolute (rad) and prismatic (m) joints by name, clipped to their limits.

        Raises:
            ValueError: for a joint the world does not have (the error lists them).
        """
        for name, value in q.items():
            joint = self._joints.get(name)
            if joint is None or isinstance(joint, PlanarJoint):
                known = sorted(n for n, j in self._joints.items() if not isinstance(j, PlanarJoint))
                raise ValueError(f"q: no joint {name!r} (joints: {known})")
            lo, hi = joint.position_lower_limits()[0], joint.position_upper_limits()[0]
            value = float(np.clip(value, lo, hi))
            if isinstance(joint, PrismaticJoint):
                joint.set_translation(self._context, value)
            else:
                joint.set_angle(self._context, value)
        self._reset_latches()

    def still(self, *, frames: int = 2, dt: float = 1.0 / 30.0) -> SyntheticMotion:
        """The scene standing still: ``frames`` frames ending now."""
        t0 = self._context.get_time()
        times = t0 + dt * np.arange(-(frames - 1), 1)
        q = {name: np.full(frames, value) for name, value in self.joint_positions().items()}
        poses = {}
        for name, j in self._joints.items():
            if isinstance(j, PlanarJoint):
                X = self._plant.EvalBodyPoseInWorld(self._context, j.child_body()).GetAsMatrix4()
                poses[name] = np.repeat(X[None], frames, axis=0)
        return SyntheticMotion(t=times, q=q, poses=poses)

    # -- action -------------------------------------------------------------------------------
    def push(self, point_W, direction_W) -> SyntheticMotion:
        """Pushes at ``point_W`` along ``direction_W`` (projected into the table plane).

        Returns the joint motion of this push: ``frames_per_push`` frames from the
        configuration before the push to the one after it settles. Pass it to
        :meth:`observe_motion` for the tracks a camera sees.

        Raises:
            ValueError: for a non-finite point or a direction without a table-plane part.
        """
        p = np.asarray(point_W, dtype=float).reshape(3)
        d = np.asarray(direction_W, dtype=float).reshape(3).copy()
        if not np.all(np.isfinite(p)) or not np.all(np.isfinite(d)):
            raise ValueError(f"point_W, direction_W: expected finite values, got {p}, {d}")
        d[2] = 0.0
        if np.linalg.norm(d) < 1e-9:
            raise ValueError(f"direction_W: expected a direction in the table plane, got {d}")
        d /= np.linalg.norm(d)
        cfg = self.config
        self._apply_latches()  # A key moved by the last push may have opened a latch.
        target = self.body_at(p)
        body = self._bodies[target]
        X_WB = self._plant.EvalBodyPoseInWorld(self._context, body)
        t0 = self._context.get_time()
        stroke = FingerStroke(
            body_index=int(body.index()),
            p_BQ=X_WB.inverse() @ p,
            start_W=p,
            direction_W=d,
            t0=t0,
            speed=cfg.push_speed,
            distance=cfg.push_distance,
            stiffness=cfg.finger_stiffness,
            damping=cfg.finger_damping,
            max_force=cfg.push_force,
        )
        port = self._diagram.get_input_port(0)
        root = self._simulator.get_mutable_context()
        total = cfg.push_duration + cfg.settle_duration
        times = np.linspace(0.0, total, cfg.frames_per_push)
        q = {name: [] for name in self._joints}
        poses = {name: [] for name, j in self._joints.items() if isinstance(j, PlanarJoint)}
        for k, t in enumerate(times):
            if k > 0:
                # Integrate to t; the finger moves until push_duration, exactly.
                if times[k - 1] < cfg.push_duration:
                    port.FixValue(root, AbstractValue.Make(stroke))
                    self._simulator.AdvanceTo(t0 + min(t, cfg.push_duration))
                port.FixValue(root, AbstractValue.Make(None))
                self._simulator.AdvanceTo(t0 + t)
            for name, joint in self._joints.items():
                if isinstance(joint, PlanarJoint):
                    X = self._plant.EvalBodyPoseInWorld(
                        self._context, joint.child_body()
                    ).GetAsMatrix4()
                    poses[name].append(X)
                elif isinstance(joint, PrismaticJoint):
                    q[name].append(float(joint.get_translation(self._context)))
                else:
                    q[name].append(float(joint.get_angle(self._context)))
        port.FixValue(root, AbstractValue.Make(None))
        self._apply_latches()
        self.pushes += 1
        motion = SyntheticMotion(
            t=t0 + times,
            q={k: np.array(v) for k, v in q.items() if v},
            poses={k: np.array(v) for k, v in poses.items()},
        )
        return motion

    def observe_motion(self, motion: SyntheticMotion) -> SyntheticSequence:
        """The tracks the camera sees of ``motion`` (pixel noise, lost features)."""
        cfg = self.config
        return generate(
            self.scene,
            motion,
            self.camera,
            self._rng,
            noise_px=cfg.noise_px,
            lost_fraction=cfg.lost_fraction,
            with_xyz=False,
        )
