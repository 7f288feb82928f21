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

Physics: gravity is off (the object lies on the table; table friction on the
links is modelled as linear damping of each free link and the joints have
viscous damping and limits), so a push moves the joints that the force has
leverage on, as pushing a chain on a table does.

Latches: a joint may be *latched* by a key joint (a door held by a bolt): while
the key joint is less than a threshold away from where it started, the locked
joint's viscous damping is raised by a large factor so that no push of the
world moves it visibly; once the key has moved far enough, the locked joint has
its normal damping again. The damping is a context parameter of the plant that
the discrete solver treats implicitly, so a stiff lock stays stable at the plant's
time step (a huge explicit Coulomb force from :class:`JointFriction` would not).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.multibody.tree import (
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

__all__ = ["JointFriction", "PlanarWorld", "PlanarWorldConfig"]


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
class PlanarWorldConfig:
    """Physical and observation parameters of the planar world.

    Attributes:
        link_mass: mass of each moving link, kg.
        revolute_friction: Coulomb friction of revolute joints, N*m.
        prismatic_friction: Coulomb friction of prismatic joints, N.
        friction_velocity: regularization velocity of the friction (rad/s or m/s).
        revolute_damping: viscous damping of revolute joints, N*m*s/rad.
        prismatic_damping: viscous damping of prismatic joints, N*s/m.
        free_damping: damping of a free base's planar motion (table friction), N*s/m.
        revolute_limit: |q| limit of revolute joints, rad.
        prismatic_limit: |q| limit of prismatic joints, m.
        push_force: magnitude of a push, N.
        push_duration: how long the force acts, s.
        settle_duration: simulated time after the push before the next one, s.
        frames_per_push: camera frames recorded per push (evenly spaced).
        time_step: discrete plant step, s.
        noise_px: pixel noise of the observed tracks, px.
        lost_fraction: share of features lost during a push.
        latched_damping_factor: a latched joint's viscous damping is its normal
            damping times this factor while its latch holds.
    """

    link_mass: float = 0.02
    revolute_friction: float = 0.006
    prismatic_friction: float = 0.12
    friction_velocity: float = 0.02
    revolute_damping: float = 2e-4
    prismatic_damping: float = 0.4
    free_damping: float = 2.0
    revolute_limit: float = 0.8
    prismatic_limit: float = 0.04
    push_force: float = 0.3
    push_duration: float = 0.15
    settle_duration: float = 0.1
    frames_per_push: int = 8
    time_step: float = 1e-3
    noise_px: float = 0.5
    lost_fraction: float = 0.01
    latched_damping_factor: float = 1e5

    def __post_init__(self):
        for name in (
            "latched_damping_factor",
            "link_mass",
            "push_force",
            "push_duration",
            "time_step",
            "revolute_limit",
            "prismatic_limit",
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a finite positive value, got {value}")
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
        tau_max = np.zeros(plant.num_velocities())
        for joint in self._joints.values():
            start, n = joint.velocity_start(), joint.num_velocities()
            if isinstance(joint, RevoluteJoint):
                tau_max[start] = cfg.revolute_friction
            elif isinstance(joint, PrismaticJoint):
                tau_max[start] = cfg.prismatic_friction
            else:  # A free base slides on the table.
                tau_max[start : start + n] = [cfg.prismatic_friction] * 2 + [cfg.revolute_friction]
        builder = DiagramBuilder()
        builder.AddSystem(plant)
        friction = builder.AddSystem(
            JointFriction(plant.num_positions(), tau_max, cfg.friction_velocity)
        )
        builder.Connect(plant.get_state_output_port(), friction.get_input_port(0))
        builder.Connect(
            friction.get_output_port(0), plant.get_applied_generalized_force_input_port()
        )
        builder.ExportInput(plant.get_applied_spatial_force_input_port(), "push")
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
        force = ExternallyAppliedSpatialForce()
        force.body_index = body.index()
        force.p_BoBq_B = X_WB.inverse() @ p
        force.F_Bq_W = SpatialForce(np.zeros(3), cfg.push_force * d)
        port = self._diagram.get_input_port(0)
        root = self._simulator.get_mutable_context()
        total = cfg.push_duration + cfg.settle_duration
        times = np.linspace(0.0, total, cfg.frames_per_push)
        t0 = self._context.get_time()
        q = {name: [] for name in self._joints}
        poses = {name: [] for name, j in self._joints.items() if isinstance(j, PlanarJoint)}
        for k, t in enumerate(times):
            if k > 0:
                # Integrate to t; the force acts until push_duration, exactly.
                if times[k - 1] < cfg.push_duration:
                    port.FixValue(root, [force])
                    self._simulator.AdvanceTo(t0 + min(t, cfg.push_duration))
                port.FixValue(root, [])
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
        port.FixValue(root, [])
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
