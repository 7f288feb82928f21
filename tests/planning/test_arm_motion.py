"""Tests of the fingertip IK and the ruckig joint trajectories on the shipped arm."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from planning.arm_motion import (
    FingertipIkConfig,
    TrajectoryConfig,
    arm_joint_indices,
    arm_limits,
    clear_pre_push_offset,
    piecewise_duration,
    piecewise_setpoint,
    plan_joint_trajectory,
    solve_fingertip_ik,
)

PACKAGE_XML = Path(__file__).resolve().parents[2] / "diagrams" / "models" / "package.xml"
Q_NOMINAL = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0])


@pytest.fixture(scope="module")
def arm_plant():
    plant = MultibodyPlant(0.001)
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(PACKAGE_XML))
    arm = parser.AddModelsFromUrl("package://ipm_models/iiwa14/iiwa14.sdf")[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", arm))
    # A free box elsewhere: its positions must be left alone by the IK.
    parser.AddModelsFromString(
        """<sdf version="1.9"><model name="box"><link name="box">
        <inertial><mass>0.1</mass></inertial></link></model></sdf>""",
        "sdf",
    )
    plant.Finalize()
    return plant, arm


def _tip(plant, ctx, arm):
    return plant.CalcRelativeTransform(
        ctx, plant.world_frame(), plant.GetFrameByName("pusher_tip", arm)
    )


def test_limits_and_indices(arm_plant):
    plant, arm = arm_plant
    limits = arm_limits(plant, arm)
    np.testing.assert_allclose(limits.effort, [320, 320, 176, 176, 110, 40, 40])
    assert np.all(limits.velocity > 1.0) and np.all(limits.lower < 0) and np.all(limits.upper > 0)
    q_idx, v_idx = arm_joint_indices(plant, arm)
    assert len(q_idx) == 7 and len(v_idx) == 7


@pytest.mark.parametrize("target", [(0.6, 0.0, 0.02), (0.45, 0.25, 0.03), (0.75, -0.2, 0.1)])
def test_ik_reaches_target_with_constraints(arm_plant, target):
    plant, arm = arm_plant
    ctx = plant.CreateDefaultContext()
    box_q = plant.GetPositions(ctx, plant.GetModelInstanceByName("box")).copy()
    config = FingertipIkConfig()
    result = solve_fingertip_ik(plant, ctx, arm, target, q_seed=Q_NOMINAL, config=config)
    assert result.success, result.reason
    assert result.reason == ""
    limits = arm_limits(plant, arm)
    assert np.all(result.q >= limits.lower - 1e-6) and np.all(result.q <= limits.upper + 1e-6)
    plant.SetPositions(ctx, arm, result.q)
    X_WT = _tip(plant, ctx, arm)
    assert np.linalg.norm(X_WT.translation() - target) < 2e-3
    # Fingertip pointing down within the cone.
    tilt = np.arccos(-X_WT.rotation().matrix()[2, 2])
    assert tilt <= config.max_tilt + 1e-3
    for name in config.clearance_frames:
        z = plant.CalcRelativeTransform(
            ctx, plant.world_frame(), plant.GetFrameByName(name, arm)
        ).translation()[2]
        assert z >= config.clearance - 1e-4
    np.testing.assert_array_equal(
        plant.GetPositions(ctx, plant.GetModelInstanceByName("box")), box_q
    )


@pytest.mark.parametrize("lean", [(1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (-0.6, 0.8, 0.0)])
def test_ik_leans_the_tool_only_toward_the_given_direction(arm_plant, lean):
    plant, arm = arm_plant
    ctx = plant.CreateDefaultContext()
    config = FingertipIkConfig()
    target = np.array([0.6, 0.05, 0.1])
    lean = np.asarray(lean)
    result = solve_fingertip_ik(
        plant, ctx, arm, target, q_seed=Q_NOMINAL, config=config, lean_W=lean
    )
    assert result.success, result.reason
    plant.SetPositions(ctx, arm, result.q)
    axis = _tip(plant, ctx, arm).rotation().matrix()[:, 2]  # flange -> fingertip
    assert np.arccos(-axis[2]) <= config.max_tilt + 1e-3
    # Horizontally the fingertip is ahead of the flange along lean (or straight below it):
    # the rod leans away from what a push along lean presses on.
    assert axis @ lean >= -1e-3
    with pytest.raises(ValueError, match="lean_W"):
        solve_fingertip_ik(plant, ctx, arm, target, q_seed=Q_NOMINAL, lean_W=[np.nan, 0, 0])


@pytest.mark.parametrize("target", [(1.6, 0.0, 0.02), (0.6, 0.0, -0.2)])
def test_ik_reports_unreachable(arm_plant, target):
    plant, arm = arm_plant
    ctx = plant.CreateDefaultContext()
    result = solve_fingertip_ik(plant, ctx, arm, target, q_seed=Q_NOMINAL)
    assert not result.success
    assert "IK failed" in result.reason
    assert result.q.shape == (7,)


def test_ik_rejects_bad_input(arm_plant):
    plant, arm = arm_plant
    ctx = plant.CreateDefaultContext()
    with pytest.raises(ValueError, match="p_WT"):
        solve_fingertip_ik(plant, ctx, arm, [np.nan, 0, 0], q_seed=Q_NOMINAL)
    with pytest.raises(ValueError, match="q_seed"):
        solve_fingertip_ik(plant, ctx, arm, [0.6, 0, 0.1], q_seed=np.zeros(3))


def test_trajectory_through_waypoints_respects_limits():
    vmax = np.array([1.48, 1.48, 1.75, 1.31, 2.27, 2.36, 2.36])
    config = TrajectoryConfig()
    q0 = np.zeros(7)
    v0 = np.full(7, 0.05)
    wp1 = np.array([0.3, 0.6, -0.2, -1.0, 0.1, 0.5, 0.0])
    wp2 = np.array([0.1, 0.9, 0.0, -1.4, 0.0, 0.7, 0.2])
    traj = plan_joint_trajectory(q0, v0, [wp1, wp2], velocity_limits=vmax, config=config)
    assert np.all(np.diff(traj.times) > 0)
    np.testing.assert_allclose(traj.q[0], q0)
    np.testing.assert_allclose(traj.v[0], v0)
    np.testing.assert_allclose(traj.q[-1], wp2)
    np.testing.assert_allclose(traj.v[-1], 0.0, atol=1e-9)
    assert np.all(np.abs(traj.v) <= vmax * config.velocity_scale + 1e-6)
    amax = config.max_acceleration * config.acceleration_scale
    assert np.all(np.abs(traj.a) <= amax + 1e-6)
    # The first waypoint is passed at rest.
    k = int(np.argmin(np.linalg.norm(traj.q - wp1, axis=1)))
    assert np.linalg.norm(traj.q[k] - wp1) < 1e-5
    assert np.linalg.norm(traj.v[k]) < 1e-4
    # Consistent samples: positions integrate the velocities.
    q_int = q0 + np.concatenate(
        [
            [np.zeros(7)],
            np.cumsum(np.diff(traj.times)[:, None] * 0.5 * (traj.v[1:] + traj.v[:-1]), axis=0),
        ]
    )
    np.testing.assert_allclose(q_int, traj.q, atol=2e-3)
    q, v, _ = traj.value(traj.duration + 1.0)
    np.testing.assert_allclose(q, wp2)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)
    q_mid, _, _ = traj.value(0.5 * (traj.times[10] + traj.times[11]))
    np.testing.assert_allclose(q_mid, 0.5 * (traj.q[10] + traj.q[11]))


def test_trajectory_to_where_it_is():
    traj = plan_joint_trajectory(np.ones(7), np.zeros(7), np.ones(7), velocity_limits=np.ones(7))
    assert traj.duration == 0.0
    np.testing.assert_allclose(traj.value(1.0)[0], np.ones(7))


def test_trajectory_rejects_bad_input():
    with pytest.raises(ValueError, match="waypoints"):
        plan_joint_trajectory(np.zeros(7), np.zeros(7), np.zeros(3), velocity_limits=np.ones(7))
    with pytest.raises(ValueError, match="velocity_limits"):
        plan_joint_trajectory(np.zeros(7), np.zeros(7), np.zeros(7), velocity_limits=np.zeros(7))
    with pytest.raises(ValueError, match="velocity_scale"):
        TrajectoryConfig(velocity_scale=2.0)


def test_piecewise_setpoint():
    segments = [(0.02, 0.01), (0.05, 0.05)]
    assert piecewise_duration(segments) == pytest.approx(3.0)
    assert piecewise_setpoint(segments, -1.0) == (0.0, 0.01)
    assert piecewise_setpoint(segments, 1.0) == (pytest.approx(0.01), 0.01)
    assert piecewise_setpoint(segments, 2.5) == (pytest.approx(0.045), 0.05)
    assert piecewise_setpoint(segments, 10.0) == (pytest.approx(0.07), 0.0)
    with pytest.raises(ValueError, match="speeds"):
        piecewise_setpoint([(0.1, 0.0)], 1.0)


def test_clear_pre_push_offset_steps_back_past_an_obstacle():
    contact = np.array([0.6, 0.0, 0.05])
    d = np.array([1.0, 0.0, 0.0])
    kw = dict(offset=0.03, max_offset=0.06, radius=0.02, z_top=0.3, step=0.005)
    # Nothing in the way: the planned offset.
    assert clear_pre_push_offset(np.zeros((0, 3)), contact, d, **kw) == (0.03, None)
    # The pushed link's own face (at the contact, as high as the hover) is 3 cm away.
    face = np.array([[0.6, 0.0, z] for z in np.linspace(0.0, 0.2, 21)])
    assert clear_pre_push_offset(face, contact, d, **kw) == (0.03, None)
    # Points at and just above the pre-push height do not count (the allowance).
    low = np.array([[0.57, 0.0, 0.052]])
    assert clear_pre_push_offset(low, contact, d, **kw) == (0.03, None)
    # A lintel from x = 0.56 to 0.59 at z = 0.2: the column must stay 2 cm behind 0.56.
    lintel = np.array([[x, 0.0, 0.2] for x in np.linspace(0.56, 0.59, 7)])
    offset, z = clear_pre_push_offset(lintel, contact, d, **kw)
    assert z is None
    assert offset == pytest.approx(0.06)  # the pre-push point at x = 0.54
    # Above the descent's top it does not matter.
    assert clear_pre_push_offset(lintel, contact, d, **{**kw, "z_top": 0.15}) == (0.03, None)
    # Too wide to clear within max_offset: the planned offset and the obstacle's height.
    wide = np.array([[x, 0.0, 0.2] for x in np.linspace(0.5, 0.59, 19)])
    assert clear_pre_push_offset(wide, contact, d, **kw) == (0.03, pytest.approx(0.2))
    with pytest.raises(ValueError, match="direction_W"):
        clear_pre_push_offset(lintel, contact, [0, 0, 0], **kw)
    with pytest.raises(ValueError, match="max_offset"):
        clear_pre_push_offset(lintel, contact, d, **{**kw, "max_offset": 0.01})
    with pytest.raises(ValueError, match="points_W"):
        clear_pre_push_offset([[np.nan, 0, 0]], contact, d, **kw)
