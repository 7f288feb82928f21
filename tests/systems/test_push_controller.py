"""System tests of the PushController: fixed input ports, and a short closed loop."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from perception.evidence import PushCommand
from planning.arm_motion import arm_limits, solve_fingertip_ik
from systems.push_controller import Phase, PushController, PushControllerConfig

PACKAGE_XML = Path(__file__).resolve().parents[2] / "diagrams" / "models" / "package.xml"
Q_HOME = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0])
GOOD = PushCommand(
    contact_point_W=[0.6, 0.0, 0.03],
    direction_W=[1, 0, 0],
    distance=0.05,
    max_force=10.0,
    action="push_major",
)


def _add_arm(plant):
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(PACKAGE_XML))
    arm = parser.AddModelsFromUrl("package://ipm_models/iiwa14/iiwa14.sdf")[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", arm))
    return arm


@pytest.fixture(scope="module")
def arm_plant():
    plant = MultibodyPlant(0.001)
    arm = _add_arm(plant)
    plant.Finalize()
    return plant, arm


def _gravity(plant, arm, q):
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, arm, q)
    return -plant.CalcGravityGeneralizedForces(ctx)


class _Bench:
    """The controller alone with fixed inputs, advanced by its own simulator."""

    def __init__(self, plant, arm, config=None):
        # Direct feedthrough (control_period=0): the torque follows the fixed inputs at once.
        config = config or PushControllerConfig(control_period=0.0)
        self.dut = PushController(plant, arm, config=config)
        self.context = self.dut.CreateDefaultContext()
        self.sim = Simulator(self.dut, self.context)
        self.set_state(Q_HOME)

    def set_state(self, q, v=None):
        v = np.zeros(7) if v is None else v
        self.dut.GetInputPort("arm.state").FixValue(self.context, np.concatenate([q, v]))

    def command(self, value):
        self.dut.GetInputPort("command").FixValue(self.context, value)

    def advance(self, dt):
        self.sim.AdvanceTo(self.context.get_time() + dt)

    def out(self, name):
        return self.dut.GetOutputPort(name).Eval(self.context)

    def advance_until(self, phase, max_time):
        """Advances in small steps until the phase is ``phase``; returns the time taken."""
        t0 = self.context.get_time()
        while self.phase != phase and self.context.get_time() - t0 < max_time:
            self.advance(0.01)
        return self.context.get_time() - t0

    @property
    def phase(self):
        return Phase(int(self.out("phase")[0]))


def test_ports(arm_plant):
    dut = PushController(*arm_plant)
    assert [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())] == [
        "arm.state",
        "command",
        "object_points",
    ]
    names = [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())]
    assert names == ["torque", "phase", "phase_name", "done", "status"]
    assert dut.GetOutputPort("torque").size() == 7


def test_idle_holds_against_gravity(arm_plant):
    plant, arm = arm_plant
    bench = _Bench(plant, arm)
    bench.advance(0.05)
    assert bench.phase == Phase.IDLE and bench.out("phase_name") == "idle"
    assert bench.out("done") is False
    np.testing.assert_allclose(bench.out("torque"), _gravity(plant, arm, Q_HOME), atol=1e-6)


@pytest.mark.parametrize(
    "command, reason",
    [
        (
            PushCommand(contact_point_W=[1.5, 0.0, 0.03], direction_W=[1, 0, 0], distance=0.05),
            "unreachable",
        ),
        (
            PushCommand(contact_point_W=[0.6, 0.0, -0.05], direction_W=[1, 0, 0], distance=0.05),
            "below",
        ),
        (
            PushCommand(contact_point_W=[0.5, 0.0, 1.2], direction_W=[1, 0, 0], distance=0.05),
            "IK failed",
        ),
        ("not a command", "expected a PushCommand"),
    ],
)
def test_bad_command_is_rejected_with_a_reason(arm_plant, command, reason):
    plant, arm = arm_plant
    bench = _Bench(plant, arm)
    bench.advance(0.02)
    bench.command(command)
    bench.advance(0.02)
    assert bench.phase == Phase.REJECTED
    assert reason in bench.out("status")
    assert bench.out("done") is True
    # The arm holds still where it is: only gravity compensation at rest.
    np.testing.assert_allclose(bench.out("torque"), _gravity(plant, arm, Q_HOME), atol=1e-6)
    # A good command afterwards is accepted.
    bench.command(GOOD)
    bench.advance(0.02)
    assert bench.phase == Phase.APPROACH and bench.out("status") == ""


def test_torque_limits_respected(arm_plant):
    plant, arm = arm_plant
    effort = arm_limits(plant, arm).effort
    bench = _Bench(plant, arm)
    bench.command(GOOD)
    bench.advance(0.02)
    assert bench.phase == Phase.APPROACH
    rng = np.random.default_rng(0)
    for _ in range(20):
        bench.set_state(rng.uniform(-2, 2, 7), rng.uniform(-5, 5, 7))
        tau = bench.out("torque")
        assert np.all(np.abs(tau) <= effort + 1e-9)
    bench.set_state(Q_HOME, np.full(7, np.nan))
    assert np.all(bench.out("torque") == 0.0)


def test_phase_transitions_with_fixed_states(arm_plant):
    plant, arm = arm_plant
    config = PushControllerConfig(control_period=0.0)
    bench = _Bench(plant, arm, config)
    bench.command(GOOD)
    bench.advance(0.02)
    assert bench.phase == Phase.APPROACH
    state = bench.dut.get_state(bench.context)
    plan = state.plan
    # Staying at home past the trajectory's end: no push yet (not at the pre-push pose).
    bench.advance(plan.trajectory.duration + 0.05)
    assert bench.phase == Phase.APPROACH
    # At the hover pose: the force-limited descent starts (still approaching).
    bench.set_state(plan.trajectory.q[-1])
    bench.advance(0.02)
    state = bench.dut.get_state(bench.context)
    assert bench.phase == Phase.APPROACH and state.descending
    # Slowest possible descent: all of it at the contact speed, then the settle time.
    descent = np.linalg.norm(plan.p_pre - plan.p_hover) / config.contact_speed
    # During the descent the fingertip force is capped even far from the set point.
    bench.set_state(plan.q_pre)
    tau_descent = bench.out("torque")
    # At the pre-push pose: the push starts after the descent and its settle time.
    waited = bench.advance_until(Phase.PUSH, descent + config.descend_settle_time)
    assert bench.phase == Phase.PUSH
    assert waited >= config.descend_settle_time
    tau_push = bench.out("torque")
    # At the push end: retract.
    ctx = plant.CreateDefaultContext()
    end = solve_fingertip_ik(
        plant, ctx, arm, GOOD.contact_point_W + [0.035, 0, 0], q_seed=plan.q_pre
    )
    assert end.success
    bench.set_state(end.q)
    bench.advance(0.02)
    assert bench.phase == Phase.RETRACT
    bench.advance(config.retract_duration + 0.3)
    assert bench.phase == Phase.DONE and bench.out("done") is True
    assert bench.out("status") == ""
    # The same command again is not repeated; a new one is.
    bench.command(GOOD)
    bench.advance(0.05)
    assert bench.phase == Phase.DONE
    bench.command(
        PushCommand(contact_point_W=[0.6, 0.1, 0.03], direction_W=[0, 1, 0], distance=0.04)
    )
    bench.advance(0.02)
    assert bench.phase == Phase.APPROACH
    # While pushing from the pre-push pose at rest, the fingertip force is at most the cap:
    # tau - g = J^T F, so |F| = |pinv(J^T) (tau - g)| <= max_force.
    plant.SetPositions(ctx, arm, plan.q_pre)
    J = plant.CalcJacobianTranslationalVelocity(
        ctx,
        JacobianWrtVariable.kV,
        plant.GetFrameByName("pusher_tip"),
        np.zeros(3),
        plant.world_frame(),
        plant.world_frame(),
    )
    for tau in (tau_push, tau_descent):
        F = np.linalg.lstsq(J.T, tau - _gravity(plant, arm, plan.q_pre), rcond=None)[0]
        assert np.linalg.norm(F) <= config.force_fraction * GOOD.max_force + 1e-6


def test_sampled_torque_is_held_between_control_ticks(arm_plant):
    plant, arm = arm_plant
    period = 0.004
    sampled = _Bench(plant, arm, PushControllerConfig(control_period=period))
    direct = _Bench(plant, arm)
    for bench in (sampled, direct):
        bench.command(GOOD)
        bench.advance(0.02)
        assert bench.phase == Phase.APPROACH
    q1 = Q_HOME + 0.05
    v1 = np.full(7, 0.1)
    sampled.set_state(q1, v1)
    direct.set_state(q1, v1)
    # Right after the state changed the sampled torque is still the old one ...
    held = sampled.out("torque").copy()
    assert np.max(np.abs(held - direct.out("torque"))) > 1.0
    # ... and after the next control tick it is the control law's at that time.
    t_tick = (np.floor(sampled.context.get_time() / period + 1e-9) + 1) * period
    sampled.sim.AdvanceTo(t_tick + 1e-6)
    direct.sim.AdvanceTo(t_tick)
    np.testing.assert_allclose(sampled.out("torque"), direct.out("torque"), atol=1e-6)
    # It stays there until the tick after.
    sampled.set_state(Q_HOME)
    np.testing.assert_allclose(sampled.out("torque"), direct.out("torque"), atol=1e-6)
    with pytest.raises(ValueError, match="control_period"):
        PushControllerConfig(control_period=-0.001)


def test_descent_that_lands_early_pushes_from_the_landing_point(arm_plant):
    """A fingertip held at the hover pose (landed on something) while the descent's set
    point moves on: the push starts from there as soon as the lag exceeds landing_lag,
    not after the whole descent (the set point would run far below the fingertip)."""
    plant, arm = arm_plant
    config = PushControllerConfig(control_period=0.0)
    bench = _Bench(plant, arm, config)
    bench.command(GOOD)
    bench.advance(0.02)
    plan = bench.dut.get_state(bench.context).plan
    bench.set_state(plan.trajectory.q[-1])
    bench.advance(plan.trajectory.duration + 0.05)
    state = bench.dut.get_state(bench.context)
    assert state.descending
    descent = np.linalg.norm(plan.p_pre - plan.p_hover) / config.descend_speed
    # Moving (the base joint turning at 0.2 rad/s: the fingertip at about 0.1 m/s) it is
    # not a landing, however far behind the set point.
    bench.set_state(plan.trajectory.q[-1], np.r_[0.2, np.zeros(6)])
    bench.advance(0.2 * descent)
    assert bench.phase == Phase.APPROACH
    # Still for less than landing_time (a drift turning round): not a landing either.
    bench.set_state(plan.trajectory.q[-1])
    bench.advance(0.5 * config.landing_time)
    bench.set_state(plan.trajectory.q[-1], np.r_[0.2, np.zeros(6)])
    bench.advance(2 * config.update_period)
    assert bench.phase == Phase.APPROACH
    bench.set_state(plan.trajectory.q[-1])
    waited = bench.advance_until(Phase.PUSH, descent)
    assert config.landing_time <= waited <= config.landing_time + 2 * config.update_period
    assert bench.phase == Phase.PUSH
    assert "blocked" in bench.out("status")
    state = bench.dut.get_state(bench.context)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, arm, plan.trajectory.q[-1])
    p_tip = plant.GetFrameByName("pusher_tip").CalcPoseInWorld(ctx).translation()
    np.testing.assert_allclose(state.p_from, p_tip, atol=1e-9)
    with pytest.raises(ValueError, match="landing_lag"):
        PushControllerConfig(landing_lag=0.0)


def test_descent_starting_behind_the_hover_point_is_not_a_landing(arm_plant):
    """The descent may start up to approach_tolerance above the hover point: that lag
    does not count; the landing test fires only once the set point has moved on."""
    plant, arm = arm_plant
    config = PushControllerConfig(control_period=0.0)
    bench = _Bench(plant, arm, config)
    bench.command(GOOD)
    bench.advance(0.02)
    plan = bench.dut.get_state(bench.context).plan
    above = solve_fingertip_ik(
        plant,
        plant.CreateDefaultContext(),
        arm,
        plan.p_hover + [0.0, 0.0, 0.015],
        q_seed=plan.trajectory.q[-1],
    )
    assert above.success
    bench.set_state(above.q)
    bench.advance(plan.trajectory.duration + 0.02)
    assert bench.dut.get_state(bench.context).descending
    # The set point has moved less than landing_lag: still descending.
    bench.advance(0.8 * config.landing_lag / config.descend_speed)
    assert bench.phase == Phase.APPROACH
    waited = bench.advance_until(Phase.PUSH, 1.0)
    assert bench.phase == Phase.PUSH and "blocked" in bench.out("status")
    assert waited < 0.5 * config.landing_lag / config.descend_speed


def test_object_points_move_the_pre_push_point_clear_of_a_lintel(arm_plant):
    """A bar above the contact point, 2 cm in front of the pushed face (a door frame's
    lintel): with its points the pre-push point moves back until the descent is clear."""
    plant, arm = arm_plant
    blind = _Bench(plant, arm)
    blind.command(GOOD)
    blind.advance(0.02)
    plan_blind = blind.dut.get_state(blind.context).plan
    # The fingertip centre at the blind pre-push point is 3 cm in front of the contact.
    np.testing.assert_allclose(plan_blind.p_pre, GOOD.contact_point_W - [0.03, 0, 0])
    x = np.linspace(0.57, 0.60, 7)  # a bar from the face 3 cm back, 6-8 cm high
    y = np.linspace(-0.1, 0.1, 21)
    z = np.linspace(0.06, 0.08, 3)
    bar = np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1).reshape(-1, 3)
    bench = _Bench(plant, arm)
    bench.dut.GetInputPort("object_points").FixValue(bench.context, bar)
    bench.command(GOOD)
    bench.advance(0.02)
    assert bench.phase == Phase.APPROACH
    plan = bench.dut.get_state(bench.context).plan
    config = bench.dut.config
    # Clear of the bar's back (x = 0.57) by the fingertip radius and the margin.
    clear = 0.57 - config.fingertip_radius - config.column_margin
    assert plan.p_pre[0] <= clear + 1e-9 and plan.p_pre[0] > clear - 0.006
    assert plan.push_length == pytest.approx(plan_blind.push_length + 0.57 - plan.p_pre[0])
    assert plan.pre_push_gap == pytest.approx(0.6 - plan.p_pre[0] - config.fingertip_radius)
    # Bad points reject the command with a reason.
    bad = _Bench(plant, arm)
    bad.dut.GetInputPort("object_points").FixValue(bad.context, np.zeros((4, 2)))
    bad.command(GOOD)
    bad.advance(0.02)
    assert bad.phase == Phase.REJECTED and "object_points" in bad.out("status")


def test_the_approach_rises_over_an_object_between_the_fingertip_and_the_hover_point(arm_plant):
    """A wall 25 cm tall stands between where the fingertip was left (low, behind it) and
    the next hover point (an open door's leaf between the last push and one on its far
    face): with the wall's points the approach first rises straight up to 5 cm above the
    wall and crosses there; blind, it sweeps through it."""
    plant, arm = arm_plant
    low = solve_fingertip_ik(
        plant, plant.CreateDefaultContext(), arm, np.array([0.45, 0.15, 0.05]), q_seed=Q_HOME
    )
    assert low.success
    y = np.linspace(0.02, 0.3, 29)
    z = np.linspace(0.0, 0.25, 26)
    wall = np.stack(np.meshgrid([0.5], y, z, indexing="ij"), axis=-1).reshape(-1, 3)

    def crossing_heights(points):
        bench = _Bench(plant, arm)
        bench.set_state(low.q)
        if points is not None:
            bench.dut.GetInputPort("object_points").FixValue(bench.context, points)
        bench.command(GOOD)
        bench.advance(0.02)
        assert bench.phase == Phase.APPROACH
        plan = bench.dut.get_state(bench.context).plan
        tips = np.array([bench.dut._tip_position(q) for q in plan.trajectory.q])
        # The samples where the fingertip passes over the wall's line (x = 0.5, y > 0.02).
        over = (np.abs(tips[:, 0] - 0.5) < 0.01) & (tips[:, 1] > 0.02)
        assert np.any(over)
        return tips[over, 2], tips

    heights, tips = crossing_heights(wall)
    assert heights.min() > 0.25
    # It rose first: high above the start before it had moved 2 cm sideways.
    near_start = np.linalg.norm(tips[:, :2] - [0.45, 0.15], axis=1) < 0.02
    assert tips[near_start, 2].max() >= 0.3 - 0.01
    blind, _ = crossing_heights(None)
    assert blind.min() < 0.25


def test_push_times_out_when_blocked(arm_plant):
    plant, arm = arm_plant
    config = PushControllerConfig(push_timeout_margin=0.5, control_period=0.0)
    bench = _Bench(plant, arm, config)
    bench.command(GOOD)
    bench.advance(0.02)
    plan = bench.dut.get_state(bench.context).plan
    bench.set_state(plan.trajectory.q[-1])
    bench.advance(plan.trajectory.duration + 0.05)
    bench.set_state(plan.q_pre)
    bench.advance_until(
        Phase.PUSH,
        np.linalg.norm(plan.p_pre - plan.p_hover) / config.contact_speed
        + config.descend_settle_time,
    )
    assert bench.phase == Phase.PUSH
    # Held at the pre-push pose (blocked): the push gives up after its duration + margin.
    waited = bench.advance_until(
        Phase.RETRACT, plan.push_length / config.contact_speed + config.push_timeout_margin
    )
    assert bench.phase == Phase.RETRACT
    assert waited >= plan.push_length / config.push_speed + config.push_timeout_margin
    assert "timed out" in bench.out("status")


def _arm_in_a_loop(time_step: float, config=None):
    """The arm alone in a plant with its PushController closing the loop, at Q_HOME."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step)
    arm = _add_arm(plant)
    plant.Finalize()
    ctrl = builder.AddSystem(PushController(plant, arm, config=config or PushControllerConfig()))
    builder.Connect(plant.get_state_output_port(arm), ctrl.GetInputPort("arm.state"))
    builder.Connect(ctrl.GetOutputPort("torque"), plant.get_actuation_input_port(arm))
    sim = Simulator(builder.Build())
    root = sim.get_mutable_context()
    plant_ctx = plant.GetMyContextFromRoot(root)
    ctrl_ctx = ctrl.GetMyContextFromRoot(root)
    plant.SetPositions(plant_ctx, arm, Q_HOME)
    return sim, root, plant, plant_ctx, arm, ctrl, ctrl_ctx


def test_closed_loop_push_on_the_arm():
    sim, root, plant, plant_ctx, arm, ctrl, ctrl_ctx = _arm_in_a_loop(0.001)
    ctrl.GetInputPort("command").FixValue(ctrl_ctx, GOOD)
    tip = plant.GetFrameByName("pusher_tip")
    seen = []
    xs = []
    while root.get_time() < 12.0:
        sim.AdvanceTo(root.get_time() + 0.05)
        phase = ctrl.GetOutputPort("phase_name").Eval(ctrl_ctx)
        if not seen or seen[-1] != phase:
            seen.append(phase)
        p = plant.CalcRelativeTransform(plant_ctx, plant.world_frame(), tip).translation()
        if phase == "push":
            xs.append(p)
        if phase == "done":
            break
    assert seen == ["approach", "push", "retract", "done"]
    xs = np.array(xs)
    # The fingertip pushed along +x from behind the contact point past it, at contact height.
    assert xs[0, 0] < 0.6 - 0.025 and xs[-1, 0] > 0.6 + 0.02
    assert np.all(np.abs(xs[:, 1]) < 0.01) and np.all(np.abs(xs[:, 2] - 0.03) < 0.01)
    p_end = plant.CalcRelativeTransform(plant_ctx, plant.world_frame(), tip).translation()
    assert p_end[2] > 0.08


Q_PARK = np.array([0.0, -0.115, 0.0, -1.777, 0.0, 1.48, 0.0])  # the station's initial posture


def test_the_arm_parks_after_the_retract_rising_over_the_objects_first():
    """With ``park_q`` the retract ends at that posture (out of the camera's view): the
    fingertip first rises straight up above the objects under it, then goes there."""
    config = PushControllerConfig(park_q=tuple(Q_PARK))
    sim, root, plant, plant_ctx, arm, ctrl, ctrl_ctx = _arm_in_a_loop(0.001, config)
    ctrl.GetInputPort("command").FixValue(ctrl_ctx, GOOD)
    # A 16 cm tall column of object points beside the push's end, where the retract leaves
    # the fingertip.
    column = np.array([[0.68, 0.0, z] for z in np.linspace(0.0, 0.16, 9)])
    ctrl.GetInputPort("object_points").FixValue(ctrl_ctx, column)
    tip = plant.GetFrameByName("pusher_tip")
    seen, path = [], []
    while root.get_time() < 20.0:
        sim.AdvanceTo(root.get_time() + 0.02)
        phase = ctrl.GetOutputPort("phase_name").Eval(ctrl_ctx)
        if not seen or seen[-1] != phase:
            seen.append(phase)
        if phase == "retract" and ctrl.get_state(ctrl_ctx).park is not None:
            path.append(
                plant.CalcRelativeTransform(plant_ctx, plant.world_frame(), tip).translation()
            )
        if phase == "done":
            break
    assert seen == ["approach", "push", "retract", "done"]
    assert ctrl.GetOutputPort("status").Eval(ctrl_ctx) == ""
    q = plant.GetPositions(plant_ctx, arm)
    np.testing.assert_allclose(q, Q_PARK, atol=0.03)
    path = np.array(path)
    start = path[0]
    away = np.linalg.norm(path[:, :2] - start[:2], axis=1) > 0.03
    # Before it moved 3 cm sideways the fingertip was above the column plus the clearance.
    assert away.any() and path[np.argmax(away), 2] >= 0.16 + config.transit_clearance - 0.01
    # The next approach goes back to where the park began (above the column) first.
    unpark = ctrl.get_state(ctrl_ctx).unpark_q
    assert unpark is not None
    ctrl.GetInputPort("command").FixValue(
        ctrl_ctx,
        PushCommand(contact_point_W=[0.6, 0.1, 0.03], direction_W=[1, 0, 0], distance=0.04),
    )
    sim.AdvanceTo(root.get_time() + 0.05)
    plan = ctrl.get_state(ctrl_ctx).plan
    assert ctrl.GetOutputPort("phase_name").Eval(ctrl_ctx) == "approach"
    gaps = np.linalg.norm(plan.trajectory.q - unpark, axis=1)
    assert gaps[0] > 0.1 and gaps.min() < 1e-6  # from the park, through the unpark pose


def test_a_park_posture_of_the_wrong_size_is_refused():
    with pytest.raises(ValueError, match="park_q"):
        PushControllerConfig(park_q=(0.0, 1.0))


def test_a_far_link_is_approached_from_a_lower_pose_when_the_tip_starts_high(arm_plant):
    """The approach rises to at least the fingertip's start height above the hover point;
    over a far link (0.81 m out) that pose is out of reach from a tip left 0.7 m high, so
    the rise is lowered (or left out) instead of refusing the push."""
    plant, arm = arm_plant
    config = PushControllerConfig(control_period=0.0)
    start = solve_fingertip_ik(
        plant,
        plant.CreateDefaultContext(),
        arm,
        np.array([0.35, 0.0, 0.7]),
        q_seed=Q_HOME,
        q_nominal=Q_HOME,
        config=config.ik,
    )
    assert start.success, start.reason
    bench = _Bench(plant, arm, config)
    bench.set_state(start.q)
    bench.advance(0.02)
    far = PushCommand(
        contact_point_W=[0.75, 0.3, 0.05], direction_W=[0, -1, 0], distance=0.05, max_force=10.0
    )
    bench.command(far)
    bench.advance(0.02)
    assert bench.phase == Phase.APPROACH, bench.out("status")
    assert bench.out("status") == ""


def test_the_descent_keeps_the_fingertip_on_its_line_from_the_hover_point():
    """The posture target follows the descent: with it at the pre-push configuration from
    the switch on, the fingertip left its line by 2.8 cm here (3.7 cm on the office door, whose
    post the rod then hit)."""
    sim, root, plant, plant_ctx, arm, ctrl, ctrl_ctx = _arm_in_a_loop(0.002)
    # The office door's hinge-side push: a 20 cm descent at x = 0.425.
    command = PushCommand(
        contact_point_W=[0.49, 0.1, 0.155],
        direction_W=[1, 0, 0],
        distance=0.05,
        max_force=15.0,
        action="push_major",
    )
    ctrl.GetInputPort("command").FixValue(ctrl_ctx, command)
    tip = plant.GetFrameByName("pusher_tip")
    off_line = []
    while root.get_time() < 8.0:
        sim.AdvanceTo(root.get_time() + 0.01)
        state = ctrl.get_state(ctrl_ctx)
        if state.phase != Phase.APPROACH:
            break
        if state.descending:
            p = plant.CalcRelativeTransform(plant_ctx, plant.world_frame(), tip).translation()
            off_line.append(np.linalg.norm(p[:2] - state.plan.p_pre[:2]))
    assert state.phase == Phase.PUSH
    assert len(off_line) > 100
    assert max(off_line) < 0.005
