"""Tests of the target-configuration MPC (planning/target_mpc.py).

The models are built by hand as SDF strings: a door on the table (a 0.3 m leaf on a
vertical hinge) and a drawer (a box sliding along -x out of a cabinet toward the arm). The
"real" object is simulated from the command alone: a door rotates by
``eta * atan(d_perp / r)`` (a point pushed along a straight line at radius ``r``), a drawer
moves by ``eta * d . axis``, with an efficiency ``eta`` the planner does not know and noise
on the estimate.
"""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from perception.evidence import DiscoveredBody, DiscoveredJoint, KinematicModel
from planning.target_mpc import (
    MpcState,
    TargetModel,
    TargetMpcConfig,
    check_target,
    manipulate,
    plan_push,
    reactive_plan,
    reactive_push,
    select_contact,
    solve_push_distances,
    target_model_from_kinematic_model,
    update_after_push,
)

HINGE_W = np.array([0.5, 0.2, 0.0])
LEAF_LENGTH = 0.3
DOOR_UPPER = math.radians(100.0)  # the observed range is [0, 100] degrees
DOOR_NOISE = math.radians(0.3)  # noise of the simulated estimate, rad

DOOR_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="door">
  <link name="body_0">
    <collision name="post"><pose>0.5 0.2 0.1 0 0 0</pose>
      <geometry><box><size>0.02 0.02 0.2</size></box></geometry></collision>
  </link>
  <joint name="fix" type="fixed"><parent>world</parent><child>body_0</child></joint>
  <link name="body_1">
    <inertial><mass>1</mass></inertial>
    <collision name="leaf"><pose>{cx} 0.2 0.085 0 0 0</pose>
      <geometry><box><size>{length} 0.02 0.15</size></box></geometry></collision>
  </link>
  <joint name="hinge" type="revolute"><parent>body_0</parent><child>body_1</child>
    <pose relative_to="body_1">0.5 0.2 0 0 0 0</pose>
    <axis><xyz>0 0 1</xyz><limit><lower>0</lower><upper>{upper}</upper></limit></axis>
  </joint>
</model></sdf>
"""

DRAWER_AXIS_W = np.array([-1.0, 0.0, 0.0])

DRAWER_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="drawer">
  <link name="body_0">
    <collision name="cabinet"><pose>0.8 0 0.06 0 0 0</pose>
      <geometry><box><size>0.3 0.3 0.12</size></box></geometry></collision>
  </link>
  <joint name="fix" type="fixed"><parent>world</parent><child>body_0</child></joint>
  <link name="body_2">
    <inertial><mass>1</mass></inertial>
    <collision name="box"><pose>0.75 0 0.05 0 0 0</pose>
      <geometry><box><size>0.3 0.25 0.08</size></box></geometry></collision>
  </link>
  <joint name="slide" type="prismatic"><parent>body_0</parent><child>body_2</child>
    <axis><xyz>-1 0 0</xyz><limit><lower>0</lower><upper>0.2</upper></limit></axis>
  </joint>
</model></sdf>
"""


def _build(sdf: str, **kwargs) -> TargetModel:
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    Parser(plant).AddModelsFromString(sdf, "sdf")
    plant.Finalize()
    return TargetModel(plant, scene_graph=scene_graph, **kwargs)


def door_model(length=LEAF_LENGTH, upper=DOOR_UPPER, **kwargs) -> TargetModel:
    sdf = DOOR_SDF.format(cx=0.51 + length / 2, length=length, upper=upper)
    return _build(sdf, **kwargs)


@pytest.fixture(scope="module")
def door():
    return door_model()


@pytest.fixture(scope="module")
def drawer():
    return _build(DRAWER_SDF)


class SimulatedDoor:
    """The 'real' door: turns by eta * atan(d_perp / r) per push, estimate with noise."""

    def __init__(self, q0, eta, rng, noise=DOOR_NOISE):
        self.q, self.eta, self.rng, self.noise = q0, eta, rng, noise
        self.trace = [q0]

    def estimate(self):
        return {"hinge": self.q + self.rng.normal(0.0, self.noise)}

    def execute(self, command):
        r_vec = command.contact_point_W - HINGE_W
        r_vec[2] = 0.0
        r = float(np.linalg.norm(r_vec))
        tangent = np.cross([0.0, 0.0, 1.0], r_vec / r)
        d_perp = command.distance * float(command.direction_W @ tangent)
        self.q += self.eta * math.atan2(d_perp, r)
        self.trace.append(self.q)


class SimulatedDrawer:
    """The 'real' drawer: moves by eta * d . axis per push, estimate with noise."""

    def __init__(self, q0, eta, rng, noise=0.0005):
        self.q, self.eta, self.rng, self.noise = q0, eta, rng, noise
        self.trace = [q0]

    def estimate(self):
        return {"slide": self.q + self.rng.normal(0.0, self.noise)}

    def execute(self, command):
        self.q += self.eta * command.distance * float(command.direction_W @ DRAWER_AXIS_W)
        self.trace.append(self.q)


# --------------------------------------------------------------------------- contacts


@pytest.mark.parametrize("q, sign", [(0.0, 1), (0.6, 1), (0.6, -1), (1.2, -1)])
def test_door_contact_far_from_axis_and_perpendicular(door, q, sign):
    c, why = select_contact(door, {"hinge": q}, "hinge", sign)
    assert c is not None, why
    r_vec = c.contact_point_W - HINGE_W
    r_vec[2] = 0.0
    r = np.linalg.norm(r_vec)
    # The far end of the leaf (a fingertip radius from its edge), not near the hinge.
    assert r == pytest.approx(LEAF_LENGTH - 0.015, abs=0.012)
    assert c.gain == pytest.approx(r, rel=0.02)
    # Perpendicular to the radius, in the table plane, turning the door the asked way.
    assert abs(c.direction_W @ r_vec) / r < 1e-6
    assert abs(c.direction_W[2]) < 1e-9
    tangent = np.cross([0.0, 0.0, 1.0], r_vec / r)
    assert sign * (c.direction_W @ tangent) == pytest.approx(1.0, abs=1e-6)
    # Pushed from outside: the face's outward normal points against the push.
    assert c.normal_W @ c.direction_W < -0.99
    assert c.contact_point_W[2] >= 0.0155 - 1e-12


def test_door_contact_sides_differ(door):
    up, _ = select_contact(door, {"hinge": 0.5}, "hinge", 1)
    down, _ = select_contact(door, {"hinge": 0.5}, "hinge", -1)
    # Opposite (the two faces' radii differ by the 2 cm thickness: a 4 degree angle).
    assert up.direction_W @ down.direction_W == pytest.approx(-1.0, abs=3e-3)
    # The two faces of the 2 cm thick leaf.
    assert np.linalg.norm(up.contact_point_W[:2] - down.contact_point_W[:2]) == pytest.approx(
        0.02, abs=1e-3
    )


def test_drawer_contact_along_the_axis(drawer):
    c, why = select_contact(drawer, {"slide": 0.1}, "slide", -1)
    assert c is not None, why
    assert c.direction_W @ (-DRAWER_AXIS_W) == pytest.approx(1.0, abs=1e-9)
    assert c.gain == pytest.approx(1.0, abs=1e-9)
    # The drawer's front face (x = 0.6 - q), near the middle of its width.
    assert c.contact_point_W[0] == pytest.approx(0.6 - 0.1, abs=1e-9)
    assert c.normal_W @ DRAWER_AXIS_W == pytest.approx(1.0)


def _bar(x, y0, y1, z0, z1, step=0.005):
    """Points on a bar's surface: the box x, [y0, y1] x [z0, z1] seen as a grid."""
    ys, zs = np.meshgrid(np.arange(y0, y1 + 1e-9, step), np.arange(z0, z1 + 1e-9, step))
    return np.stack([np.full(ys.size, x), ys.ravel(), zs.ravel()], 1)


def test_drawer_contact_avoids_a_handle_the_fingertip_would_meet_first(drawer):
    from planning.target_mpc import _meets_first

    config = TargetMpcConfig()
    q = {"slide": 0.1}
    face_x = 0.6 - 0.1
    plain, _ = select_contact(drawer, q, "slide", -1, config)
    zc = plain.contact_point_W[2]
    # The drawer's face itself (at the contact) and a stray point are no obstacle.
    face = _bar(face_x, -0.125, 0.125, 0.01, 0.09, step=0.01)
    stray = np.array([[face_x - 0.03, plain.contact_point_W[1], 0.06]])
    same, _ = select_contact(drawer, q, "slide", -1, config, scene_points_W=np.r_[face, stray])
    assert same.contact_point_W == pytest.approx(plain.contact_point_W)
    # A bar handle 4.5 cm in front of the face, 2.5-3.5 cm above the contact, y in
    # [-0.06, 0.06]: the rod above the fingertip would meet it first.
    bar = _bar(face_x - 0.045, -0.06, 0.06, zc + 0.025, zc + 0.035)
    u = plain.direction_W[None]
    assert _meets_first(plain.contact_point_W[None], u, bar, config)[0]
    c, _ = select_contact(drawer, q, "slide", -1, config, scene_points_W=np.r_[face, bar])
    assert c.rejected["fingertip path meets another surface first"] > 0
    assert not _meets_first(c.contact_point_W[None], u, bar, config)[0]
    assert c.gain == pytest.approx(plain.gain)  # the same face, clear of the bar
    # The sphere's path (the bar's top 8 or 15.5 mm above the push line: a hit or a graze
    # that first_touch, from points thinned to one per centimetre, may miss) and the rod's
    # band (25 mm above) meet it; 22 mm to the side of the line, nothing does.
    top3 = np.repeat([[face_x - 0.045, 0.0, zc]], 3, axis=0)
    for dz in (0.008, 0.0155, 0.025):
        assert _meets_first(np.array([[face_x, 0.0, zc - dz]]), u, top3, config)[0]
    assert not _meets_first(np.array([[face_x, 0.022, zc]]), u, top3, config)[0]
    # Beyond the look-ahead or behind the contact: no obstacle.
    far = _bar(face_x - 0.08, -0.06, 0.06, zc + 0.025, zc + 0.035)
    behind = _bar(face_x + 0.02, -0.06, 0.06, zc + 0.025, zc + 0.035)
    assert not _meets_first(plain.contact_point_W[None], u, np.r_[far, behind], config)[0]
    # A bar across the whole face at every height: every candidate meets it, the test is
    # dropped and the choice is the plain one.
    wall = _bar(face_x - 0.03, -0.2, 0.2, 0.0, 0.12)
    c, _ = select_contact(drawer, q, "slide", -1, config, scene_points_W=wall)
    assert c.contact_point_W == pytest.approx(plain.contact_point_W)
    assert "fingertip path meets another surface first" not in c.rejected
    # None or no points: as without.
    for empty in (None, np.zeros((0, 3))):
        c, _ = select_contact(drawer, q, "slide", -1, config, scene_points_W=empty)
        assert c.contact_point_W == pytest.approx(plain.contact_point_W)
    with pytest.raises(ValueError, match="scene_points_W"):
        select_contact(drawer, q, "slide", -1, config, scene_points_W=[[0.0, np.nan, 0.0]])
    with pytest.raises(ValueError, match="path_min_points"):
        TargetMpcConfig(path_min_points=0)
    with pytest.raises(ValueError, match="path_margin"):
        TargetMpcConfig(path_margin=-0.001)


def test_an_oblique_push_meets_its_own_face_unless_the_face_is_left_out():
    """Pushed 30 deg oblique to a flat face, the fingertip's path crosses the face's own
    depth points (one per centimetre) beside the contact; with ``path_skip_pushed_face``
    they are the face being pushed, not an obstacle, and a bar in front still is."""
    from planning.target_mpc import _meets_first

    n = np.array([-1.0, 0.0, 0.0])  # the face x = 0.5, facing -x
    a = math.radians(30.0)
    u = np.array([[math.cos(a), math.sin(a), 0.0]])
    contact = np.array([[0.5, 0.0, 0.03]])
    face = _bar(0.5, -0.1, 0.1, 0.0, 0.06, step=0.01)
    bar = _bar(0.5 - 0.03, -0.03, 0.03, 0.045, 0.05)
    plain, skip = TargetMpcConfig(), TargetMpcConfig(path_skip_pushed_face=True)
    assert _meets_first(contact, u, face, plain, n[None])[0]
    assert not _meets_first(contact, u, face, skip, n[None])[0]
    assert _meets_first(contact, u, np.r_[face, bar], skip, n[None])[0]
    # Head on, the face's points lie at the contact, never ahead of it.
    assert not _meets_first(contact, -n[None], face, plain, n[None])[0]


def test_the_loop_avoids_a_handle_in_the_scene_points(drawer):
    """``manipulate`` and ``reactive_push`` ask ``scene_points`` before each plan."""
    zc = select_contact(drawer, {"slide": 0.1}, "slide", -1)[0].contact_point_W[2]
    bar = _bar(0.6 - 0.1 - 0.045, -0.06, 0.06, zc + 0.025, zc + 0.035)
    for loop in (manipulate, reactive_push):
        calls = []
        real = SimulatedDrawer(0.1, 1.0, np.random.default_rng(0))
        commands = []

        def execute(command, real=real, commands=commands):
            commands.append(command)
            real.execute(command)

        def scene(calls=calls, real=real):
            calls.append(1)
            return bar + np.array([0.1 - real.q, 0.0, 0.0])

        result = loop(drawer, real.estimate, execute, "slide=7cm", budget=6, scene_points=scene)
        assert result.reached and len(calls) == len(commands) + 1
        for command in commands:
            beside = abs(command.contact_point_W[1]) > 0.06 + 0.021
            clear = command.contact_point_W[2] < zc + 0.025 - 0.021
            assert beside or clear, command.contact_point_W


def test_opening_the_drawer_needs_a_pull_and_is_refused(drawer):
    c, why = select_contact(drawer, {"slide": 0.05}, "slide", 1)
    assert c is None and "pulling is not planned" in why
    # Even with a longer reach: behind the drawer's back face is the cabinet.
    config = TargetMpcConfig(max_reach=1.5)
    c, why = select_contact(drawer, {"slide": 0.05}, "slide", 1, config)
    assert c is None and "inside the object" in why
    plan = plan_push(drawer, {"slide": 0.05}, "slide=15cm")
    assert plan.status == "infeasible" and plan.command is None
    assert "pulling" in plan.message


def test_reach_limits_refuse_far_objects(door):
    config = TargetMpcConfig(max_reach=0.45)
    c, why = select_contact(door, {"hinge": 0.0}, "hinge", 1, config)
    assert c is None and "reach" in why


def test_link_points_replace_geometry():
    # Hand-given points on the leaf only (a line of points at mid height), no geometry.
    x = np.linspace(0.52, 0.8, 15)
    pts = np.stack([x, np.full_like(x, 0.19), np.full_like(x, 0.05)], axis=1)
    pts = np.concatenate([pts, pts + [0.0, 0.02, 0.0]])
    model = door_model(link_points={"body_1": pts})
    c, why = select_contact(model, {"hinge": 0.0}, "hinge", 1)
    assert c is not None, why
    assert c.contact_point_W[0] == pytest.approx(0.8)
    assert c.contact_point_W[1] == pytest.approx(0.19)
    with pytest.raises(ValueError, match="no bodies.*'nope'"):
        door_model(link_points={"nope": pts})


# --------------------------------------------------------------------------- the QP


def test_qp_full_pushes_far_from_target_and_exact_last_push():
    config = TargetMpcConfig(overshoot_guard=False)
    kw = dict(gain=0.3, efficiency=1.0, pessimistic_efficiency=1.5, tolerance=0.035)
    d, q, status = solve_push_distances(0.0, 1.0, lower=-10, upper=10, config=config, **kw)
    assert status == "optimal"
    assert d[0] == pytest.approx(config.max_push_distance, rel=1e-4)
    # 0.1 rad at 0.3 m/rad needs 30 mm: one push, the rest zero.
    d, q, _ = solve_push_distances(0.0, 0.1, lower=-10, upper=10, config=config, **kw)
    assert d[0] == pytest.approx(0.03, rel=2e-3)
    assert np.all(d[1:] < 1e-4)
    assert q[-1] == pytest.approx(0.1, abs=1e-3)
    # Downwards as well.
    d, q, _ = solve_push_distances(0.5, 0.4, lower=-10, upper=10, config=config, **kw)
    assert d[0] == pytest.approx(0.03, rel=2e-3) and q[1] == pytest.approx(0.4, abs=1e-3)
    # With the overshoot guard the pessimistic (x1.5) motion stops one tolerance past it.
    guarded = TargetMpcConfig(overshoot_guard=True)
    d, q, _ = solve_push_distances(0.0, 0.1, lower=-10, upper=10, config=guarded, **kw)
    assert 1.5 * d.sum() / 0.3 == pytest.approx(0.1 + 0.035, abs=1e-4)
    assert q[1] < 0.1


def test_qp_range_constraint_with_pessimistic_efficiency():
    config = TargetMpcConfig()
    # Target at the bound: the pessimistic prediction (x1.5) must stay within it.
    d, q, status = solve_push_distances(
        0.0,
        0.3,
        gain=0.3,
        efficiency=1.0,
        pessimistic_efficiency=1.5,
        lower=-1.0,
        upper=0.3,
        tolerance=0.035,
        config=config,
    )
    assert status == "optimal"
    assert 1.5 * d.sum() / 0.3 <= 0.3 + 1e-6
    assert d.sum() / 0.3 == pytest.approx(0.2, abs=1e-3)  # stops at bound / 1.5
    with pytest.raises(ValueError, match="gain"):
        solve_push_distances(
            0,
            1,
            gain=0.0,
            efficiency=1,
            pessimistic_efficiency=1,
            lower=0,
            upper=1,
            tolerance=0.1,
        )
    with pytest.raises(ValueError, match="pessimistic_efficiency"):
        solve_push_distances(
            0,
            1,
            gain=1.0,
            efficiency=1,
            pessimistic_efficiency=0.5,
            lower=0,
            upper=1,
            tolerance=0.1,
        )


# --------------------------------------------------------------------------- closed loop


def _linear_door(door, q0):
    """The analytic model exactly: the joint moves by d / gain of the chosen contact."""
    state = {"q": q0}

    def estimate():
        return {"hinge": state["q"]}

    def execute(command):
        c, _ = select_contact(door, {"hinge": state["q"]}, "hinge", 1)
        r_vec = command.contact_point_W - HINGE_W
        r_vec[2] = 0.0
        tangent = np.cross([0, 0, 1.0], r_vec / np.linalg.norm(r_vec))
        state["q"] += command.distance * float(command.direction_W @ tangent) / c.gain

    return estimate, execute


def test_known_model_converges_in_the_expected_number_of_pushes(door, drawer):
    # The efficiency prior's uncertainty as it was when these counts were worked out (the
    # default, 1.0, is more cautious before the first observation).
    config = TargetMpcConfig(overshoot_guard=False, efficiency_uncertainty=0.5)
    estimate, execute = _linear_door(door, 0.0)
    gain = select_contact(door, {"hinge": 0.0}, "hinge", 1)[0].gain
    target = math.radians(60.0)
    result = manipulate(door, estimate, execute, {"hinge": target}, budget=20, config=config)
    assert result.reached and result.reason == "reached"
    # Linear model, efficiency 1: full pushes until the error is within aim_fraction of
    # the tolerance.
    aim = config.aim_fraction * math.radians(config.tolerance_deg)
    assert result.num_pushes == math.ceil((target - aim) * gain / config.max_push_distance)
    assert abs(result.errors["hinge"]) <= aim
    # Drawer closing 12 cm -> 2 cm with efficiency 1: exactly two 50 mm pushes.
    real = SimulatedDrawer(0.12, 1.0, np.random.default_rng(0), noise=0.0)
    result = manipulate(drawer, real.estimate, real.execute, "slide=2cm", config=config)
    assert result.reached and result.num_pushes == 2
    assert abs(real.q - 0.02) < 1e-4
    # The overshoot guard (default) trusts the unproven efficiency less: 50 mm, then
    # 55 mm / (1 + 0.5 / sqrt(2)) = 40.6 mm (the pessimistic motion ends 5 mm past the
    # target), then the rest.
    real = SimulatedDrawer(0.12, 1.0, np.random.default_rng(0), noise=0.0)
    guarded = TargetMpcConfig(efficiency_uncertainty=0.5)
    result = manipulate(drawer, real.estimate, real.execute, "slide=2cm", config=guarded)
    distances = [r.plan.command.distance for r in result.history]
    assert result.reached and len(distances) == 3
    assert distances[:2] == pytest.approx([0.05, 0.055 / (1 + 0.5 / math.sqrt(2))], rel=1e-3)
    # The default prior: a pessimistic efficiency of 2 before any observation (the largest
    # one an observation may give: 50 mm may move it 100 mm, to the target exactly), then
    # 1 + 1 / sqrt(2) after one: 55 mm / 1.71.
    real = SimulatedDrawer(0.12, 1.0, np.random.default_rng(0), noise=0.0)
    result = manipulate(drawer, real.estimate, real.execute, "slide=2cm")
    distances = [r.plan.command.distance for r in result.history]
    assert result.reached and distances[0] == pytest.approx(0.05, rel=1e-3)
    assert distances[1] == pytest.approx(0.055 / (1 + 1.0 / math.sqrt(2)), rel=1e-3)


@pytest.mark.parametrize("eta", [0.6, 0.85, 1.0, 1.2])
def test_closed_loop_with_unknown_efficiency_reaches_the_door_target(door, eta):
    config = TargetMpcConfig()
    rng = np.random.default_rng(int(eta * 100))
    real = SimulatedDoor(0.0, eta, rng)
    result = manipulate(door, real.estimate, real.execute, "hinge=70deg", budget=25)
    assert result.reason == "reached", result.message
    assert abs(real.q - math.radians(70)) <= math.radians(2.0) + 3 * real.noise
    nominal = math.radians(70) * 0.295 / config.max_push_distance
    assert result.num_pushes <= math.ceil(nominal / eta) + 3
    # The efficiency estimate learned the hidden efficiency (atan makes it a little lower).
    assert result.state.efficiency["hinge"] == pytest.approx(eta, rel=0.2)


@pytest.mark.parametrize("eta", [0.6, 1.2])
def test_closed_loop_drawer(drawer, eta):
    real = SimulatedDrawer(0.15, eta, np.random.default_rng(3))
    result = manipulate(drawer, real.estimate, real.execute, "slide=35mm", budget=10)
    assert result.reason == "reached", result.message
    assert abs(real.q - 0.035) <= 0.005 + 3 * real.noise
    assert result.num_pushes <= math.ceil(0.115 / 0.05 / eta) + 2


def _allowed(model, config):
    out = {}
    for name, j in model.joints.items():
        m = config.margin(j.type)
        out[name] = (j.lower - m, j.upper + m)
    return out


@pytest.mark.parametrize("eta", [0.7, 1.0, 1.2])
def test_range_constraint_is_never_violated(eta):
    config = TargetMpcConfig()
    door = door_model(upper=math.radians(45.0))
    lo, hi = _allowed(door, config)["hinge"]
    # Target at the edge of the observed range; the true efficiency is unknown (prior 1.0).
    real = SimulatedDoor(0.0, eta, np.random.default_rng(7), noise=0.0)
    result = manipulate(door, real.estimate, real.execute, "hinge=45deg", budget=30)
    assert result.reason == "reached", result.message
    for record in result.history:
        plan = record.plan
        for value in (plan.q_predicted, plan.q_pessimistic, *plan.horizon_q[1:]):
            assert lo - 1e-9 <= value <= hi + 1e-9
        assert record.in_range
    assert all(lo - 1e-9 <= q <= hi + 1e-9 for q in real.trace)


def test_reactive_baseline_overshoots_where_the_mpc_does_not():
    config = TargetMpcConfig(reactive_gain_m_per_rad=0.6)
    door = door_model(upper=math.radians(45.0))
    _, hi = _allowed(door, config)["hinge"]
    real = SimulatedDoor(0.1, 1.2, np.random.default_rng(7), noise=0.0)
    result = reactive_push(door, real.estimate, real.execute, "hinge=45deg", config=config)
    assert max(real.trace) > hi  # no prediction, no range constraint
    assert not all(r.in_range for r in result.history)
    real = SimulatedDoor(0.1, 1.2, np.random.default_rng(7), noise=0.0)
    manipulate(door, real.estimate, real.execute, "hinge=45deg", config=config)
    assert max(real.trace) <= hi + 1e-9


def test_reactive_baseline_reaches_a_plain_target(door):
    real = SimulatedDoor(0.0, 1.0, np.random.default_rng(1))
    result = reactive_push(door, real.estimate, real.execute, "hinge=30deg", budget=40)
    assert result.reason == "reached"
    assert all(r.plan.command.action == "reactive" for r in result.history)


def test_budget_spent_and_already_reached(door):
    real = SimulatedDoor(0.0, 1.0, np.random.default_rng(2))
    result = manipulate(door, real.estimate, real.execute, "hinge=80deg", budget=2)
    assert result.reason == "budget spent" and not result.reached
    assert result.num_pushes == 2
    assert "budget" in result.message
    real = SimulatedDoor(math.radians(29.0), 1.0, np.random.default_rng(2), noise=0.0)
    result = manipulate(door, real.estimate, real.execute, "hinge=30deg", budget=5)
    assert result.reason == "reached" and result.num_pushes == 0


def test_after_a_stall_the_other_side_of_a_free_joint_is_pushed():
    """Pushing one blade of a pair of scissors turned the whole tool: the joint stalled.
    The planner then pushes the other body (the floating parent, the other way) with an
    efficiency of its own, keeps to it while it works, and stops after it stalls too. The
    stalls that moved the tool teach no efficiency."""
    even = _build(FREE_DRAWER_SDF.replace("<mass>0.2</mass>", "<mass>6</mass>"))
    config = TargetMpcConfig(max_reach=1.5)
    c, _ = select_contact(even, {"slide": 0.1}, "slide", -1, config)
    assert c.body == "body_1"
    c, _ = select_contact(even, {"slide": 0.1}, "slide", -1, config, other_side=True)
    assert c.body == "body_0" and c.direction_W @ [1.0, 0.0, 0.0] == pytest.approx(1.0)
    # A side that cannot be pushed (a welded parent) leaves the child.
    c, _ = select_contact(door_model(), {"hinge": 0.3}, "hinge", 1, other_side=True)
    assert c.body == "body_1"

    even.set_configuration({"slide": 0.15})
    X = even.body_pose_W("body_0").GetAsMatrix4()

    def run(moves_on):
        q, X_WB, state, bodies = 0.15, X.copy(), MpcState(), []
        for _ in range(6):
            plan = plan_push(even, {"slide": q, "body_0": X_WB}, {"slide": 0.05}, state, config)
            if plan.status != "moving":
                return plan, bodies, state
            bodies.append(plan.contact.body)
            X_WB = X_WB.copy()
            if plan.contact.body in moves_on:
                q += plan.unit_motion
            else:  # the whole tool slid 2 cm along the push
                X_WB[:3, 3] += 0.02 * plan.command.direction_W
            state = update_after_push(state, plan, {"slide": q, "body_0": X_WB}, config)
        return plan, bodies, state

    plan, bodies, state = run({"body_0"})
    assert plan.status == "reached"
    assert bodies[0] == "body_1" and set(bodies[1:]) == {"body_0"}  # it keeps to it
    assert state.efficiency["slide via body_0"] == pytest.approx(1.0)
    # The stall that moved the tool says which side to push, not the side's efficiency.
    assert "slide" not in state.efficiency and list(state.observations) == ["slide via body_0"]
    assert not state.slack  # the pushes engaged: no free travel
    plan, bodies, _ = run(set())
    assert plan.status == "infeasible" and bodies == ["body_1", "body_0", "body_1"]


def test_it_aims_inside_the_tolerance_and_settles_within_it(door):
    """1.5 deg off (inside the 2 deg tolerance, outside half of it): one more push; with
    no push left to make (budget, stalls) that is "reached"; 0.8 deg off: reached; 2.5
    deg off with the budget spent: "budget spent"."""
    config = TargetMpcConfig()
    target = {"hinge": math.radians(30.0)}
    near = {"hinge": math.radians(28.5)}
    assert plan_push(door, near, target, config=config).status == "moving"
    spent = plan_push(door, near, target, config=config, budget_left=0)
    assert spent.status == "reached" and "budget" in spent.message and spent.command is None
    stalled = MpcState(stalls={"hinge": 1})  # within the tolerance one stall is enough
    assert plan_push(door, near, target, stalled, config).status == "reached"
    # ... unless near its edge (1.9 deg off): there max_stalls, as outside it.
    edge_q = {"hinge": math.radians(28.1)}
    assert plan_push(door, edge_q, target, stalled, config).status == "moving"
    given_up = MpcState(stalls={"hinge": config.max_stalls})
    assert plan_push(door, edge_q, target, given_up, config).status == "reached"
    assert reactive_plan(door, near, target, config, budget_left=0).status == "reached"
    assert plan_push(door, {"hinge": math.radians(29.2)}, target, config=config).status == (
        "reached"
    )
    far = {"hinge": math.radians(27.5)}
    assert plan_push(door, far, target, config=config, budget_left=0).status == "budget spent"
    # Within the tolerance, a push whose shortest length could pass the target by more
    # than the tolerance is not made (a door pushed from 1.99 deg off turned 4.7 deg).
    coarse = TargetMpcConfig(min_push_distance=0.03)
    settled = plan_push(door, near, target, config=coarse)
    assert settled.status == "reached" and "shortest push" in settled.message
    assert plan_push(door, far, target, config=coarse).status == "moving"  # outside: pushed
    edge = TargetMpcConfig(aim_fraction=1.0)  # the old stop, at the tolerance's edge
    assert plan_push(door, near, target, config=edge).status == "reached"
    with pytest.raises(ValueError, match="aim_fraction"):
        TargetMpcConfig(aim_fraction=0.0)


def test_a_push_that_moved_nothing_is_extended_by_its_free_travel(door):
    """A push that stopped short of the real surface (a model box a few mm off a thin
    blade's edge) moved nothing: the next push on that side adds the travel it showed free,
    the efficiency estimate stays, and the range constraint counts only the push beyond
    it. Without re-perception nothing is learned; max_stalls misses give up."""
    config = TargetMpcConfig()
    state = MpcState()
    plan = plan_push(door, {"hinge": 0.3}, "hinge=10deg", state, config)
    assert plan.status == "moving" and plan.slack == 0.0
    d0 = plan.command.distance
    missed = update_after_push(state, plan, {"hinge": 0.3}, config)
    assert missed.stalls["hinge"] == 1 and missed.pushes == 1
    assert missed.efficiency == {} and missed.observations == {}  # no efficiency evidence
    assert missed.slack["hinge"] == pytest.approx(min(config.max_slack, d0 - 0.005))
    assert not missed.other_side.get("hinge", False)  # the same side, farther
    again = plan_push(door, {"hinge": 0.3}, "hinge=10deg", missed, config)
    assert again.contact.body == plan.contact.body
    assert again.slack == pytest.approx(missed.slack["hinge"])
    assert again.command.distance == pytest.approx(
        again.slack + again.unit_motion * -1 * again.contact.gain
    )
    assert again.q_pessimistic == pytest.approx(plan.q_pessimistic)  # beyond the slack
    assert "free travel" in again.message
    # The joint moves on the second push: the estimate is of the push beyond the slack.
    moved = update_after_push(missed, again, {"hinge": 0.3 + 0.5 * again.unit_motion}, config)
    assert moved.stalls["hinge"] == 0 and moved.efficiency["hinge"] == pytest.approx(0.5)
    assert moved.slack["hinge"] == missed.slack["hinge"]  # the face is still that far
    # Not re-perceived: a stall, nothing else.
    blind = update_after_push(state, plan, {"hinge": 0.3}, config, observed=False)
    assert blind.stalls["hinge"] == 1 and not blind.slack and blind.efficiency == {}
    # Misses in a row: the slack grows to max_slack, then the joint is given up.
    q, s = 0.3, MpcState()
    for _ in range(config.max_stalls):
        p = plan_push(door, {"hinge": q}, "hinge=10deg", s, config)
        assert p.status == "moving"
        s = update_after_push(s, p, {"hinge": q}, config)
    assert s.slack["hinge"] == pytest.approx(config.max_slack)
    last = plan_push(door, {"hinge": q}, "hinge=10deg", s, config)
    assert last.status == "infeasible" and "did not move" in last.message


def test_a_short_push_that_moved_nothing_is_deepened_next_time(door):
    """A push of about min_push_distance that moved nothing shows no free travel (the
    controller may stop that short): without more, the same push was repeated until the
    joint was given up (office door, tasks seed 9: a door that had swung 2.5 times as far
    as predicted, then 2.0 deg to go from the other face). The side's next push is one
    min_push_distance deeper, beyond which the range constraint counts."""
    config = TargetMpcConfig()
    q = {"hinge": 0.3}
    target = {"hinge": 0.3 + math.radians(2.2)}  # beyond the tolerance
    state = MpcState(efficiency={"hinge": 2.5}, observations={"hinge": 2})
    plan = plan_push(door, q, target, state, config)
    assert plan.status == "moving"
    assert plan.command.distance == pytest.approx(config.min_push_distance)
    missed = update_after_push(state, plan, q, config)
    assert missed.stalls["hinge"] == 1
    assert missed.slack["hinge"] == pytest.approx(config.min_push_distance)
    again = plan_push(door, q, target, missed, config)
    assert again.status == "moving" and again.contact.body == plan.contact.body
    assert again.command.distance == pytest.approx(2 * config.min_push_distance)
    assert again.q_pessimistic == pytest.approx(plan.q_pessimistic)  # beyond the slack


def test_free_travel_and_efficiency_belong_to_the_face_pushed(door):
    """Scissors, tasks seed 5: one arm of the free blade showed 19.5 mm of free travel and
    an efficiency of 0.34; both taken to the blade's other arm, pushed the other way, made
    a 50 mm push that turned the joint 15.9 deg for the 11.4 wanted. Another face of the
    same side starts afresh (no free travel, no lower efficiency than the prior, the first
    push's pessimistic factor); each face keeps its own."""
    config = TargetMpcConfig()
    q = {"hinge": 0.6}
    state = MpcState()
    opening = plan_push(door, q, "hinge=80deg", state, config)
    assert opening.face_key == opening.efficiency_key == "hinge"
    state = update_after_push(state, opening, q, config)  # nothing moved: free travel
    free = state.slack["hinge"]
    assert free > 0
    again = plan_push(door, q, "hinge=80deg", state, config)
    assert again.face_key == "hinge" and again.slack == pytest.approx(free)
    q = {"hinge": 0.6 + 0.3 * again.unit_motion}  # a weak face: efficiency 0.3
    state = update_after_push(state, again, q, config)
    assert state.efficiency["hinge"] == pytest.approx(0.3)
    down = {"hinge": q["hinge"] - math.radians(8.0)}
    closing = plan_push(door, q, down, state, config)
    assert closing.status == "moving" and closing.face_key == "hinge face 2"
    assert closing.contact.normal_B @ opening.contact.normal_B < 0  # the leaf's other face
    assert closing.slack == 0.0 and closing.efficiency == config.initial_efficiency
    # With the first face's memory the push would be longer, by the free travel too.
    inherited = MpcState(efficiency={"hinge": 0.3}, observations={"hinge": 1}, slack=state.slack)
    longer = plan_push(door, q, down, inherited, config)
    assert longer.command.distance > closing.command.distance + free
    moved = {"hinge": q["hinge"] + closing.unit_motion}
    state = update_after_push(state, closing, moved, config)
    assert state.efficiency["hinge face 2"] == pytest.approx(1.0)
    assert state.efficiency["hinge"] == pytest.approx(0.3) and len(state.faces["hinge"]) == 2
    # Back on the first face: its free travel and efficiency again.
    back = plan_push(door, moved, "hinge=80deg", state, config)
    assert back.face_key == "hinge" and back.slack == pytest.approx(free)
    assert back.efficiency == pytest.approx(0.3)
    with pytest.raises(ValueError, match="same_face_deg"):
        TargetMpcConfig(same_face_deg=200.0)


def test_a_new_face_may_borrow_the_observations_of_the_estimate_it_takes(door):
    """The office door, tasks seed 2: one face's push turned the leaf twice as far as
    planned (the upper bound, 2.0, learned); the other face took 2.0 and a first push's
    pessimistic factor 2, and a 5 mm push risked leaving the range. With
    ``new_face_borrows_observations`` it takes that face's factor (one observation:
    1 + 1 / sqrt(2)); what it learns is still its own."""
    q = {"hinge": 0.8}
    plain, borrow = TargetMpcConfig(), TargetMpcConfig(new_face_borrows_observations=True)
    motion = {}
    for name, config in (("plain", plain), ("borrow", borrow)):
        state = MpcState()
        opening = plan_push(door, q, "hinge=85deg", state, config)
        moved = {"hinge": q["hinge"] + 2.5 * opening.unit_motion}
        state = update_after_push(state, opening, moved, config)
        assert state.efficiency["hinge"] == pytest.approx(2.0)
        closing = plan_push(door, moved, "hinge=40deg", state, config)
        assert closing.status == "moving" and closing.face_key == "hinge face 2"
        assert closing.efficiency == pytest.approx(2.0) and closing.slack == 0.0
        motion[name] = (closing.q_pessimistic - moved["hinge"]) / closing.unit_motion
        after = {"hinge": moved["hinge"] + closing.unit_motion}
        state = update_after_push(state, closing, after, config)
        assert state.efficiency["hinge face 2"] == pytest.approx(1.0)  # its own, afresh
    assert motion["plain"] == pytest.approx(4.0)
    assert motion["borrow"] == pytest.approx(2.0 * (1.0 + 1.0 / math.sqrt(2.0)))


def test_pushes_not_re_perceived_bound_the_next_ones_by_what_they_may_have_moved(drawer):
    """A drawer whose front the arm hid moved 5.1 mm in each of three pushes that were not
    re-perceived (counted as stalls) and passed its target by 7.5 mm (tasks seed 3). A
    blind push may have moved the joint up to its pessimistic motion (MpcState.unseen);
    from the second in a row, the range and overshoot constraints hold for all of that."""
    config = TargetMpcConfig()
    q, target = {"slide": 0.10}, {"slide": 0.092}
    plan = plan_push(drawer, q, target, MpcState(), config)
    assert plan.status == "moving"
    reach = plan.q_pessimistic - q["slide"]
    assert reach < 0
    once = update_after_push(MpcState(), plan, q, config, observed=False)
    assert once.unseen["slide"] == pytest.approx((reach, 0.0))
    assert once.stalls["slide"] == 1 and once.efficiency == {} and once.blind["slide"] == 1
    # One push not re-perceived alone does not bound the next (most hardly moved).
    again = plan_push(drawer, q, target, once, config)
    assert again.status == "moving"
    assert again.command.distance == pytest.approx(plan.command.distance)
    blind = update_after_push(once, again, q, config, observed=False)
    assert blind.unseen["slide"] == pytest.approx((2 * reach, 0.0))
    after = plan_push(drawer, q, target, blind, config)
    assert after.status == "infeasible" and "not re-perceived" in after.message
    # A re-perceived push ends the run of blind ones (what they may have moved stays).
    seen_now = update_after_push(blind, again, {"slide": again.q_predicted}, config)
    assert seen_now.blind["slide"] == 0 and seen_now.unseen == blind.unseen
    # A re-perceived push learns nothing of the sort.
    seen = update_after_push(MpcState(), plan, {"slide": plan.q_predicted}, config)
    assert seen.unseen == {}
    # Far from the target, the next push is only shortened.
    far = {"slide": 0.06}
    farther = plan_push(drawer, q, far, blind, config)
    assert farther.status == "moving"
    ahead = 2 * reach
    assert farther.q_pessimistic + ahead >= far["slide"] - config.tolerance("prismatic") - 1e-9
    assert farther.command.distance < plan_push(drawer, q, far, MpcState(), config).command.distance


def test_a_blocked_joint_is_reported_infeasible(door):
    real = SimulatedDoor(0.0, 0.0, np.random.default_rng(2), noise=0.0)  # it never moves
    config = TargetMpcConfig(max_stalls=3)
    result = manipulate(door, real.estimate, real.execute, "hinge=50deg", config=config)
    assert result.reason == "infeasible"
    assert result.num_pushes == 3
    assert "did not move in 3 pushes" in result.message and "15 N" in result.message


def test_efficiency_update_is_a_recursive_mean(door):
    config = TargetMpcConfig()
    state = MpcState()
    plan = plan_push(door, {"hinge": 0.0}, "hinge=60deg", state, config)
    assert plan.status == "moving" and plan.efficiency == 1.0
    assert plan.q_pessimistic > plan.q_predicted > 0.0
    moved = 0.5 * plan.unit_motion
    state = update_after_push(state, plan, {"hinge": moved}, config)
    assert state.efficiency["hinge"] == pytest.approx(0.5)  # the first observation
    assert state.pushes == 1 and state.stalls["hinge"] == 0
    plan2 = plan_push(door, {"hinge": moved}, "hinge=60deg", state, config)
    state = update_after_push(state, plan2, {"hinge": moved + 0.7 * plan2.unit_motion}, config)
    assert state.efficiency["hinge"] == pytest.approx(0.6)  # mean of 0.5 and 0.7
    state = update_after_push(state, plan2, {"hinge": moved}, config)
    assert state.stalls["hinge"] == 1


def test_revised_model_is_used():
    short = door_model(length=0.2)
    long = door_model(length=0.3)
    real = SimulatedDoor(0.0, 1.0, np.random.default_rng(4), noise=0.0)
    calls = {"n": 0}

    def estimate():
        calls["n"] += 1
        q = {"hinge": real.q}
        return (q, long) if calls["n"] >= 2 else q

    result = manipulate(short, estimate, real.execute, "hinge=40deg")
    gains = [r.plan.contact.gain for r in result.history]
    assert gains[0] == pytest.approx(0.195, abs=0.005)
    assert all(g == pytest.approx(0.295, abs=0.005) for g in gains[1:])
    assert result.reason == "reached"


# --------------------------------------------------------------------------- bad input


def test_bad_targets(door):
    with pytest.raises(ValueError, match=r"no joint 'lid'.*\['hinge'\]"):
        check_target(door, "lid=30deg")
    with pytest.raises(ValueError, match=r"no joint 'lid'.*\['hinge'\]"):
        check_target(door, {"lid": 0.3})
    with pytest.raises(ValueError, match=r"outside the observed range \[0.00 deg, 100.00 deg\]"):
        check_target(door, "hinge=120deg")
    with pytest.raises(ValueError, match="unknown unit"):
        check_target(door, "hinge=3furlongs")
    with pytest.raises(ValueError, match="'cm'.*prismatic"):
        check_target(door, "hinge=3cm")
    with pytest.raises(ValueError, match="outside the observed range"):
        plan_push(door, {"hinge": 0.0}, "hinge=-5deg")
    assert check_target(door, "30deg") == {"hinge": pytest.approx(math.radians(30))}


def test_bad_estimates_and_arguments(door):
    with pytest.raises(ValueError, match="no estimate for the target joints"):
        plan_push(door, {}, "hinge=30deg")
    with pytest.raises(ValueError, match="q\\['hinge'\\]: expected a finite"):
        plan_push(door, {"hinge": float("nan")}, "hinge=30deg")
    with pytest.raises(ValueError, match="budget"):
        manipulate(door, lambda: {"hinge": 0.0}, lambda c: None, "hinge=30deg", budget=-1)
    with pytest.raises(ValueError, match="sign"):
        select_contact(door, {"hinge": 0.0}, "hinge", 0)
    with pytest.raises(ValueError, match="joint_ranges.*no joints \\['x'\\]"):
        door_model(joint_ranges={"x": (0, 1)})
    with pytest.raises(ValueError, match="horizon"):
        TargetMpcConfig(horizon=0)
    with pytest.raises(ValueError, match="solver"):
        TargetMpcConfig(solver="NOPE")
    with pytest.raises(ValueError, match="min_push_distance"):
        TargetMpcConfig(min_push_distance=0.1)


def test_observed_ranges_override_the_plant_limits():
    model = door_model(joint_ranges={"hinge": (0.0, math.radians(30.0))})
    assert model.joints["hinge"].upper == pytest.approx(math.radians(30.0))
    with pytest.raises(ValueError, match="outside the observed range"):
        check_target(model, "hinge=40deg")


def test_floating_base_pose_moves_the_contacts(door):
    # The same door with its post free (a tool lying on the table): its pose comes with q.
    free = _build(
        DOOR_SDF.format(cx=0.66, length=0.3, upper=DOOR_UPPER).replace(
            '<joint name="fix" type="fixed"><parent>world</parent><child>body_0</child></joint>', ""
        )
    )
    assert free.floating_bodies == ("body_0",)
    # Rotate the whole object by -20 degrees about the hinge and shift it 3 cm along y.
    a = math.radians(-20.0)
    R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    p = HINGE_W + [0.0, 0.03, 0.0] - R @ HINGE_W
    X_WB = np.eye(4)
    X_WB[:3, :3], X_WB[:3, 3] = R, p
    moved, _ = select_contact(free, {"hinge": 0.2, "body_0": X_WB}, "hinge", 1)
    fixed, _ = select_contact(door, {"hinge": 0.2}, "hinge", 1)
    assert np.allclose(moved.contact_point_W, R @ fixed.contact_point_W + p, atol=1e-9)
    assert np.allclose(moved.direction_W, R @ fixed.direction_W, atol=1e-9)
    with pytest.raises(ValueError, match="floating bodies \\['body_0'\\]"):
        select_contact(free, {"hinge": 0.2, "nope": X_WB}, "hinge", 1)
    with pytest.raises(ValueError, match="not a rotation"):
        select_contact(free, {"hinge": 0.2, "body_0": 2 * np.eye(4)}, "hinge", 1)


def test_every_pushable_link_has_an_id_the_command_names_it_by():
    """A catalog or user model's links (not ``body_<id>``) are numbered after the largest
    perceived id, so the re-perception learns the pushed body from the command."""
    from planning.reperception import pushed_body

    named = _build(
        DOOR_SDF.format(cx=0.66, length=0.3, upper=DOOR_UPPER)
        .replace("body_0", "frame")
        .replace("body_1", "leaf")
    )
    c, why = select_contact(named, {"hinge": 0.2}, "hinge", 1)
    assert c is not None, why
    assert c.body == "leaf"
    ids = {b: named.body_id(b) for b in named.bodies_with_candidates}
    assert sorted(ids.values()) == list(range(len(ids))) and ids["leaf"] >= 0
    assert {pushed_body(named, i) for i in ids.values()} == set(ids)
    assert named.body_id("nope") == -1 and pushed_body(named, -1) is None
    # Mixed: perceived ids are kept and the other links come after the largest.
    mixed = _build(DOOR_SDF.format(cx=0.66, length=0.3, upper=DOOR_UPPER).replace("body_0", "post"))
    assert mixed.bodies_with_candidates == ("post", "body_1")
    assert mixed.body_id("body_1") == 1 and mixed.body_id("post") == 2
    assert pushed_body(mixed, 1) == "body_1" and pushed_body(mixed, 2) == "post"


@pytest.mark.slow
def test_station_office_door_closed_loop():
    """The MPC through the real push controller and physics (about a minute).

    The model is the catalog door parsed into its own plant (a stand-in for the discovered
    model: perception is not in this loop) and the estimate is the ground truth plus noise.
    """
    from diagrams.demo import build_push_diagram, execute_push
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario

    scenario = Scenario(
        objects=[ObjectPlacement(name="office_door")],
        camera=CameraConfig(width=64, height=48, fps=1.0),
    )
    pd = build_push_diagram(scenario)
    obj, instances = next(iter(pd.station.objects.values()))
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    obj.add_to_plant(plant)
    plant.Finalize()
    truth = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
    ranges = {j.name: (j.lower, j.upper) for j in truth.joints if j.type == "revolute"}
    model = TargetModel(plant, scene_graph=scene_graph, joint_ranges=ranges)
    rng = np.random.default_rng(0)

    def estimate():
        gt = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
        return {j.name: j.q + rng.normal(0, DOOR_NOISE) for j in gt.joints if j.name in ranges}

    outcomes = []

    def execute(command):
        outcomes.append(execute_push(pd, command, timeout=25.0))

    result = manipulate(model, estimate, execute, "door_hinge=40deg", budget=8)
    assert result.reason == "reached", result.message
    assert all(o.phase == "done" for o in outcomes)
    assert all(o.peak_force <= 15.0 * 1.5 for o in outcomes)
    final = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
    q = next(j.q for j in final.joints if j.name == "door_hinge")
    assert abs(q - math.radians(40.0)) <= math.radians(2.0) + 3 * DOOR_NOISE
    assert result.num_pushes <= 5


def test_a_link_without_geometry_is_infeasible_not_an_error():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
    Parser(plant).AddModelsFromString(DRAWER_SDF, "sdf")
    plant.Finalize()
    model = TargetModel(plant)  # no scene graph: no candidates anywhere
    plan = plan_push(model, {"slide": 0.1}, "slide=5cm")
    assert plan.status == "infeasible" and "no contact candidates on 'body_2'" in plan.message


def _discovered_door() -> KinematicModel:
    """A perceived door as perception reports it: point clouds and a revolute joint."""
    x, y, z = np.meshgrid(
        np.linspace(0.52, 0.8, 15), [0.19, 0.21], np.linspace(0.01, 0.16, 6), indexing="ij"
    )
    leaf = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    post = np.array([[0.49, 0.19, 0.0], [0.51, 0.21, 0.2], [0.49, 0.21, 0.1], [0.51, 0.19, 0.1]])
    return KinematicModel(
        bodies=(
            DiscoveredBody(id=0, points=post, feature_ids=-np.ones(4, int), static=True),
            DiscoveredBody(id=1, points=leaf, feature_ids=-np.ones(len(leaf), int)),
        ),
        joints=(
            DiscoveredJoint(
                parent=0,
                child=1,
                type="revolute",
                confidences=[0.0, 0.0, 0.95, 0.05],
                axis=[0.0, 0.0, 1.0],
                point=[0.5, 0.2, 0.0],
                q_range=[0.0, 1.2],
            ),
        ),
        root=0,
        frame="world",
    )


def test_target_model_from_a_perceived_kinematic_model():
    model = target_model_from_kinematic_model(_discovered_door())
    assert list(model.joints) == ["joint_0_1"]
    info = model.joints["joint_0_1"]
    assert (info.lower, info.upper) == (0.0, 1.2)  # observed, not the SDF's wider limits
    c, why = select_contact(model, {"joint_0_1": 0.3}, "joint_0_1", 1)
    assert c is not None, why
    assert c.body == "body_1" and model.body_id(c.body) == 1
    assert c.gain == pytest.approx(0.3 - 0.015, abs=0.012)  # far end of the leaf's box
    real = SimulatedDoor(0.1, 0.9, np.random.default_rng(5))

    def estimate():
        return {"joint_0_1": real.estimate()["hinge"]}

    result = manipulate(model, estimate, real.execute, "joint_0_1=50deg", budget=15)
    assert result.reason == "reached", result.message
    assert all(r.plan.command.link == 1 for r in result.history)
    with pytest.raises(ValueError, match=r"outside the observed range \[0.00 deg, 68.75 deg\]"):
        check_target(model, "joint_0_1=80deg")
    camera = dataclasses.replace(_discovered_door(), frame="camera")
    with pytest.raises(ValueError, match="X_WM"):
        target_model_from_kinematic_model(camera)


def test_the_initial_estimate_ignores_a_jump_in_the_last_frame():
    """The office door (tasks seed 2, session 16): in the last frame its leaf was seen in,
    the arm began to cover it and its hinge's value jumped; the last value set the
    configuration and the modelled leaf lay off the real one."""
    from diagrams.manipulate import initial_estimate

    km = _discovered_door()
    q = np.concatenate([np.linspace(0.0, 0.4675, 40), [0.4675, 0.4675, 0.4656], np.full(5, np.nan)])
    moving = dataclasses.replace(km.joints[0], q=q)
    km = dataclasses.replace(km, joints=(moving,))
    model = target_model_from_kinematic_model(km)
    assert initial_estimate(km, model)["joint_0_1"] == pytest.approx(0.4675)
    assert initial_estimate(km, model, tail_frames=1)["joint_0_1"] == pytest.approx(0.4656)
    unseen = dataclasses.replace(km, joints=(dataclasses.replace(moving, q=None),))
    assert initial_estimate(unseen, model)["joint_0_1"] == 0.0
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="tail_frames: expected an integer >= 1"):
            initial_estimate(km, model, tail_frames=bad)


def test_a_pre_push_pose_among_static_points_is_refused():
    """The cupboard (tasks seed 0, session 15): its door pushed closed from its edge had
    the pre-push pose in the corner of the picture cube beside it (static features of the
    model's background), and every descent landed on the cube."""
    km = _discovered_door()
    model = target_model_from_kinematic_model(km)
    assert model.obstacle_points_W.shape == (4, 3)  # the post's features, world frame
    q = {"joint_0_1": 0.3}
    free, _ = select_contact(model, q, "joint_0_1", 1)
    config = TargetMpcConfig()
    pre = free.contact_point_W - free.direction_W * (
        config.fingertip_radius + config.pre_push_offset
    )
    # A static block's corner around that pre-push pose (features 1 cm apart).
    g = np.linspace(-0.01, 0.01, 3)
    corner = pre + np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    points = np.concatenate([km.bodies[0].points, corner])
    static = dataclasses.replace(
        km.bodies[0], points=points, feature_ids=-np.ones(len(points), int)
    )
    blocked_model = target_model_from_kinematic_model(
        dataclasses.replace(km, bodies=(static, km.bodies[1]))
    )
    moved, _ = select_contact(blocked_model, q, "joint_0_1", 1)
    assert moved is not None
    assert moved.rejected.get("pre-push point on a static object", 0) >= 1
    new_pre = moved.contact_point_W - moved.direction_W * (
        config.fingertip_radius + config.pre_push_offset
    )
    assert np.min(np.linalg.norm(corner - new_pre, axis=1)) > config.fingertip_radius
    # The table's own features (static, at its height) are no obstacle.
    on_table = dataclasses.replace(static, points=static.points * [1.0, 1.0, 0.0] + [0, 0, 0.003])
    flat = target_model_from_kinematic_model(
        dataclasses.replace(km, bodies=(on_table, km.bodies[1]))
    )
    same, _ = select_contact(flat, q, "joint_0_1", 1)
    np.testing.assert_allclose(same.contact_point_W, free.contact_point_W)
    mine = np.array([[0.5, 0.2, 0.1]])
    TargetModel(door_model()._plant, obstacle_points_W=mine)
    assert mine.flags.writeable  # the caller's array is copied, not frozen
    with pytest.raises(ValueError, match="obstacle_points_W"):
        TargetModel(door_model()._plant, obstacle_points_W=[[0.0, np.nan, 0.0]])
    with pytest.raises(ValueError, match="obstacle_margin"):
        TargetMpcConfig(obstacle_margin=-0.001)


def test_body_boxes_and_joint_motion_follow_the_configuration(door):
    assert door.joints["hinge"].parent == "body_0"
    door.set_configuration({"hinge": 0.0})
    ((R, p, half),) = door.body_boxes_W("body_1")
    assert np.allclose(p, [0.51 + LEAF_LENGTH / 2, 0.2, 0.085])
    door.set_configuration({"hinge": math.pi / 2})
    ((R, p, half),) = door.body_boxes_W("body_1")
    assert np.allclose(p, [0.5, 0.2 + 0.01 + LEAF_LENGTH / 2, 0.085])
    assert np.allclose(sorted(half), sorted([LEAF_LENGTH / 2, 0.01, 0.075]))
    motion = door.joint_motion_W("hinge", {"hinge": 0.3})
    assert np.allclose(motion[:3], [0, 0, 1], atol=1e-6)
    # The child point at the world origin moves as if on the leaf: v = w x (0 - hinge point).
    assert np.allclose(motion[3:], np.cross([0, 0, 1], -np.array([0.5, 0.2, 0.0])), atol=1e-4)
    with pytest.raises(ValueError, match="no body 'nope'"):
        door.body_boxes_W("nope")
    # Points on the boxes' faces where the leaf is now, about 1 cm apart.
    points = door.surface_points_W(0.01)
    boxes = door.boxes_W()
    local = [(points - p) @ R for R, p, _ in boxes]
    on_face = np.zeros(len(points), bool)
    for (_, _, half), x in zip(boxes, local, strict=True):
        inside = np.all(np.abs(x) <= half + 1e-9, axis=1)
        on_face |= inside & np.any(np.isclose(np.abs(x), half, atol=1e-9), axis=1)
    assert on_face.all() and len(points) > 2 * (LEAF_LENGTH / 0.01) * (0.15 / 0.01)
    assert np.isclose(points[:, 2], 0.085 + 0.075).any()  # the leaf's top face
    with pytest.raises(ValueError, match="spacing"):
        door.surface_points_W(0.0)
    with pytest.raises(ValueError, match="no joint 'nope'"):
        door.joint_motion_W("nope", {})


def test_clearance_exclude_leaves_a_background_box_out_of_the_clearance_check():
    # A static background box around the whole door: every pre-push point is inside it.
    sdf = DOOR_SDF.format(cx=0.51 + LEAF_LENGTH / 2, length=LEAF_LENGTH, upper=DOOR_UPPER)
    sdf = sdf.replace(
        '<collision name="post">',
        '<collision name="background"><pose>0.6 0.2 0.1 0 0 0</pose>'
        "<geometry><box><size>1.0 1.0 0.4</size></box></geometry></collision>"
        '<collision name="post">',
    )
    blocked = _build(sdf)
    choice, why = select_contact(blocked, {"hinge": 0.5}, "hinge", 1)
    assert choice is None and "inside the object" in why
    free = _build(sdf, clearance_exclude=["body_0"])
    choice, why = select_contact(free, {"hinge": 0.5}, "hinge", 1)
    assert choice is not None, why
    with pytest.raises(ValueError, match="clearance_exclude"):
        _build(sdf, clearance_exclude="body_0")


FREE_DRAWER_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="free_drawer">
  <link name="body_0">
    <inertial><mass>0.2</mass></inertial>
    <collision name="drawer"><pose>0.69 0 0.08 0 0 0</pose>
      <geometry><box><size>0.3 0.25 0.1</size></box></geometry></collision>
  </link>
  <link name="body_1">
    <inertial><mass>5</mass></inertial>
    <collision name="cabinet"><pose>0.75 0 0.1 0 0 0</pose>
      <geometry><box><size>0.3 0.3 0.2</size></box></geometry></collision>
  </link>
  <link name="body_2">
    <inertial><mass>1</mass></inertial>
    <collision name="top"><pose>0.75 0 0.25 0 0 0</pose>
      <geometry><box><size>0.3 0.3 0.1</size></box></geometry></collision>
  </link>
  <joint name="slide" type="prismatic"><parent>body_0</parent><child>body_1</child>
    <axis><xyz>1 0 0</xyz><limit><lower>0</lower><upper>0.2</upper></limit></axis>
  </joint>
  <joint name="fix_top" type="fixed"><parent>body_1</parent><child>body_2</child></joint>
</model></sdf>
"""


def test_a_light_floating_parent_is_pushed_instead_of_its_heavy_child():
    # Perception made the drawer (light, free on the table) the parent of its cabinet: q
    # grows as the cabinet moves +x from the drawer, i.e. as the drawer comes out toward
    # the arm. Closing it (q down) pushes the drawer's front away from the arm, not the
    # cabinet's back toward it.
    model = _build(FREE_DRAWER_SDF)
    assert model.body_mass("body_0") == pytest.approx(0.2)
    assert model.subtree_mass("body_1") == pytest.approx(6.0)
    assert model.subtree_mass("body_0") == pytest.approx(6.2)
    with pytest.raises(ValueError, match="no body 'nope'"):
        model.body_mass("nope")
    c, why = select_contact(model, {"slide": 0.1}, "slide", -1)
    assert c is not None, why
    assert c.body == "body_0"
    assert c.direction_W @ [1.0, 0.0, 0.0] == pytest.approx(1.0, abs=1e-9)
    assert c.normal_W @ [-1.0, 0.0, 0.0] == pytest.approx(1.0, abs=1e-9)
    assert c.contact_point_W[0] == pytest.approx(0.54, abs=1e-9)  # the drawer's front face
    assert c.gain == pytest.approx(1.0, abs=1e-9)
    # Opening it (q up) would need the drawer's back, inside the cabinet: refused.
    c, why = select_contact(model, {"slide": 0.1}, "slide", 1)
    assert c is None and "no contact on 'body_0'" in why and "pulling is not planned" in why
    # With the rule off the heavy cabinet's back would have to be pushed toward the arm.
    off = TargetMpcConfig(parent_push_mass_ratio=0.0, max_reach=1.5)
    c, why = select_contact(model, {"slide": 0.1}, "slide", -1, off)
    assert c is not None and c.body == "body_1", why
    assert c.direction_W @ [-1.0, 0.0, 0.0] == pytest.approx(1.0, abs=1e-9)
    # Equal masses: the child, as before.
    even = _build(FREE_DRAWER_SDF.replace("<mass>0.2</mass>", "<mass>6</mass>"))
    c, _ = select_contact(even, {"slide": 0.1}, "slide", -1, off)
    assert c.body == "body_1"
    with pytest.raises(ValueError, match="parent_push_mass_ratio"):
        TargetMpcConfig(parent_push_mass_ratio=-1.0)


def test_first_touch_moves_the_contact_back_to_a_handle_in_the_fingertips_path():
    from perception.evidence import PushCommand
    from planning.target_mpc import first_touch

    rng = np.random.default_rng(5)
    command = PushCommand(
        contact_point_W=np.array([0.6, -0.08, 0.18]),
        direction_W=np.array([0.0, 1.0, 0.0]),
        distance=0.03,
        max_force=15.0,
        link=3,
    )
    # The drawer's face at y = -0.08 and a bar handle 2.5 cm in front of it, around the
    # contact point; a stray pixel 3.5 cm out; the drawer's top 5 cm above the push line.
    face = np.stack(
        [rng.uniform(0.5, 0.7, 200), np.full(200, -0.08), rng.uniform(0.14, 0.22, 200)], 1
    )
    handle = np.stack(
        [rng.uniform(0.55, 0.65, 40), np.full(40, -0.105), rng.uniform(0.17, 0.19, 40)], 1
    )
    stray = np.array([[0.6, -0.115, 0.18]])
    top = np.stack([rng.uniform(0.5, 0.7, 50), rng.uniform(-0.08, 0.1, 50), np.full(50, 0.23)], 1)
    cloud = np.concatenate([face, handle, stray, top])
    moved = first_touch(command, cloud, radius=0.018, look_ahead=0.04)
    assert moved.contact_point_W == pytest.approx([0.6, -0.105, 0.18], abs=1e-9)
    assert moved.distance == command.distance and moved.link == 3
    # Only the face: it stays where it is; nothing in the path or an empty cloud: unchanged.
    assert first_touch(command, face, radius=0.018, look_ahead=0.04).contact_point_W[1] == (
        pytest.approx(-0.08)
    )
    assert first_touch(command, top, radius=0.018, look_ahead=0.04) is command
    assert first_touch(command, np.zeros((0, 3)), radius=0.018, look_ahead=0.04) is command
    # The handle beyond the look-ahead is not searched.
    assert first_touch(command, handle, radius=0.018, look_ahead=0.02) is command
    # Planned 4 cm in front of the face (above the handle, the box reached out to it):
    # forward to the face when asked, and only up to ``look_forward``.
    early = dataclasses.replace(command, contact_point_W=np.array([0.6, -0.12, 0.21]))
    ahead = first_touch(early, face, radius=0.018, look_ahead=0.04, look_forward=0.06)
    assert ahead.contact_point_W == pytest.approx([0.6, -0.08, 0.21], abs=1e-9)
    assert first_touch(early, face, radius=0.018, look_ahead=0.04, look_forward=0.03) is early
    assert first_touch(early, face, radius=0.018, look_ahead=0.04) is early
    # Something before the contact wins over a surface beyond it.
    assert first_touch(
        command, cloud, radius=0.018, look_ahead=0.04, look_forward=0.06
    ).contact_point_W == pytest.approx([0.6, -0.105, 0.18], abs=1e-9)
    with pytest.raises(ValueError, match="look_forward"):
        first_touch(command, cloud, radius=0.018, look_ahead=0.04, look_forward=-0.01)
    with pytest.raises(ValueError, match="radius"):
        first_touch(command, cloud, radius=0.0, look_ahead=0.04)
    with pytest.raises(ValueError, match="points_W"):
        first_touch(command, [[np.nan, 0, 0]], radius=0.018, look_ahead=0.04)


CHAIN_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="chain">
  <link name="body_0">
    <collision name="base"><pose>0.5 -0.2 0.02 0 0 0</pose>
      <geometry><box><size>0.06 0.06 0.04</size></box></geometry></collision>
  </link>
  <joint name="fix" type="fixed"><parent>world</parent><child>body_0</child></joint>
  <link name="body_1">
    <inertial><mass>1</mass></inertial>
    <collision name="link"><pose>0.5 -0.05 0.02 0 0 0</pose>
      <geometry><box><size>0.04 0.18 0.04</size></box></geometry></collision>
  </link>
  <joint name="a" type="revolute"><parent>body_0</parent><child>body_1</child>
    <pose relative_to="body_1">0.5 -0.15 0 0 0 0</pose>
    <axis><xyz>0 0 1</xyz><limit><lower>0</lower><upper>0.3</upper></limit></axis>
  </joint>
  <link name="body_2">
    <inertial><mass>1</mass></inertial>
    <collision name="link"><pose>0.5 0.15 0.02 0 0 0</pose>
      <geometry><box><size>0.04 0.18 0.04</size></box></geometry></collision>
  </link>
  <joint name="b" type="revolute"><parent>body_1</parent><child>body_2</child>
    <pose relative_to="body_2">0.5 0.05 0 0 0 0</pose>
    <axis><xyz>0 0 1</xyz><limit><lower>0</lower><upper>0.3</upper></limit></axis>
  </joint>
</model></sdf>
"""


def _dragging_chain(model, config, q0, target, drag, pushes=24):
    """Pushes with the planner on a chain whose push on one joint moves the other by
    ``drag[pushed]`` times its own motion (efficiency 1, exact estimates)."""
    q, state, trace, plans = dict(q0), MpcState(), [dict(q0)], []
    for _ in range(pushes):
        plan = plan_push(model, q, target, state, config)
        plans.append(plan)
        if plan.status != "moving":
            break
        after = dict(q)
        after[plan.joint] += plan.unit_motion
        for other, c in drag[plan.joint].items():
            after[other] += c * plan.unit_motion
        state = update_after_push(state, plan, after, config)
        q = after
        trace.append(dict(q))
    return plans, trace, state


def test_a_push_never_drags_another_joint_beyond_its_range():
    """The planar chain task (session 11): a push on one joint dragged the other 4.06 deg
    beyond its observed range plus margin. Here a push on ``a`` turns ``b`` by 0.45 of its
    own motion (within the prior's half), and ``b`` starts near the top of its range."""
    chain = _build(CHAIN_SDF)
    config = TargetMpcConfig()
    allowed = _allowed(chain, config)
    q0, target = {"a": 0.0, "b": 0.28}, {"a": 0.28, "b": 0.28}
    drag = {"a": {"b": 0.45}, "b": {}}

    plans, trace, state = _dragging_chain(chain, config, q0, target, drag)
    for q in trace:
        for name, (lo, hi) in allowed.items():
            assert lo - 1e-9 <= q[name] <= hi + 1e-9, (name, q[name], trace)
    assert plans[-1].status == "reached", plans[-1].message
    # The drag was learned, and while it bound the pushes on a, b was pushed back.
    assert state.drag["a"]["b"] == pytest.approx((0.45, 0.45))
    assert any(p.joint == "b" and "could drag joint 'b'" in p.message for p in plans)
    tol = math.radians(config.tolerance_deg)
    assert all(abs(trace[-1][n] - target[n]) <= tol for n in target)

    # The chain task's case: both joints at the top of their observed range after
    # discovery, targets midway, and each push drags the other joint back up by about
    # half (-0.5, -0.6 as measured): no push leaves the range, and the pair still gets
    # there, one joint after the other.
    top = {"a": 0.3, "b": 0.3}
    plans, trace, _ = _dragging_chain(
        chain, config, top, {"a": 0.15, "b": 0.15}, {"a": {"b": -0.5}, "b": {"a": -0.6}}
    )
    assert plans[-1].status == "reached" and len(plans) <= 12, plans[-1].message
    assert all(lo - 1e-9 <= q[n] <= hi + 1e-9 for q in trace for n, (lo, hi) in allowed.items())

    # Without the guard the pushes on a drive b out of its range.
    free = dataclasses.replace(config, drag_guard=False)
    _, trace, _ = _dragging_chain(chain, free, q0, target, drag)
    assert max(q["b"] for q in trace) > allowed["b"][1] + math.radians(1.0)


def test_free_travel_before_contact_does_not_fool_the_drag_guard():
    """The planar chain task (session 15): the first 6-8 mm of a push move nothing, so a
    short first push reads a small efficiency, and the longer push it then allowed turned
    its joint 1.6 times its pessimistic motion and dragged the other 0.7 deg beyond its
    range plus margin. Here each push moves its joint only past 7 mm of travel, drags the
    other back by 0.7 of its motion, and both joints start at the top of their range."""
    chain = _build(CHAIN_SDF)
    config = TargetMpcConfig()
    allowed = _allowed(chain, config)
    q, target = {"a": 0.3, "b": 0.3}, {"a": 0.15, "b": 0.15}
    state, trace = MpcState(), [dict(q)]
    for _ in range(24):
        plan = plan_push(chain, q, target, state, config)
        if plan.status != "moving":
            break
        gain = (plan.command.distance - plan.slack) / abs(plan.unit_motion)
        motion = math.copysign(max(plan.command.distance - 0.007, 0.0) / gain, plan.unit_motion)
        after = dict(q)
        after[plan.joint] += motion
        after["b" if plan.joint == "a" else "a"] -= 0.7 * motion
        state = update_after_push(state, plan, after, config)
        q = after
        trace.append(dict(q))
    assert plan.status == "reached", plan.message
    for values in trace:
        for name, (lo, hi) in allowed.items():
            assert lo - 1e-9 <= values[name] <= hi + 1e-9, (name, values[name])


def test_the_drag_prior_is_for_joints_in_series_only():
    from planning.target_mpc import drag_limit

    chain = _build(CHAIN_SDF)
    assert chain.ancestor_joints("body_2") == ["b", "a"] and chain.ancestor_joints("body_0") == []
    config = TargetMpcConfig()
    q = {"a": 0.1, "b": 0.3}
    m = config.range_margin_rad
    # b is a's descendant: a may turn only (upper + margin - b) / prior before b may leave.
    motion, other = drag_limit(chain, q, "a", 1, config=config)
    assert other == "b" and motion == pytest.approx(m / config.drag_prior)
    # Observed drag replaces the prior (widened by drag_safety, with 0 in the hull).
    state = MpcState(drag={"a": {"b": (-0.2, -0.1)}})
    motion, other = drag_limit(chain, q, "a", 1, state=state, config=config)
    # b only falls when a rises: its bottom (0 - margin) is what limits a.
    assert other == "b" and motion == pytest.approx((0.3 + m) / (0.2 * config.drag_safety))
    motion, _ = drag_limit(chain, q, "a", -1, state=state, config=config)
    assert motion == pytest.approx(m / (0.2 * config.drag_safety))
    # At the top of b's range the prior bounds the nominal motion of a side's first push
    # on a: a drag of drag_prior times it stays within b's margin.
    top, target = {"a": 0.3, "b": 0.3}, {"a": 0.15, "b": 0.3}
    first = plan_push(chain, top, target, MpcState(), config)
    assert first.joint == "a"
    assert first.command.distance == pytest.approx(m / config.drag_prior * first.contact.gain)
    strict = dataclasses.replace(config, drag_prior=2.0)
    blocked = plan_push(chain, top, target, MpcState(), strict)
    assert blocked.status == "infeasible" and "could drag joint 'b'" in blocked.message
    # Once seen, the drag bounds the pessimistic motion.
    seen = MpcState(drag={"a": {"b": (-0.5, -0.5)}}, efficiency={"a": 1.0}, observations={"a": 3})
    at_edge = {"a": 0.3, "b": 0.3 + 0.9 * m}
    settled = dataclasses.replace(strict, aim_fraction=1.0)  # b, 1.8 deg off, is done
    blocked = plan_push(chain, at_edge, target, seen, settled)
    assert blocked.status == "infeasible" and "could drag joint 'b'" in blocked.message
    # From a side's first re-perceived push on, the responses seen bound the motion of a
    # longer push (at most efficiency_bounds[1] / gain more per metre): the first push
    # above moved a by 0.5 deg of its nominal 2.5 (free travel first), so the second may
    # be only a little longer, however small the efficiency that push suggests.
    from planning.target_mpc import _pessimistic, longest_guarded_push

    moved = math.radians(0.5)
    after = {"a": 0.3 - moved, "b": 0.3}
    pushed_once = update_after_push(MpcState(), first, after, config)
    ((d1, m1),) = pushed_once.responses["a"]
    assert (d1, m1) == pytest.approx((first.command.distance, moved))
    second = plan_push(chain, after, target, pushed_once, config)
    room = m / config.drag_prior
    k = config.efficiency_bounds[1] / second.contact.gain
    assert second.joint == "a"
    assert second.command.distance == pytest.approx(first.command.distance + (room - moved) / k)
    assert second.command.distance == pytest.approx(
        longest_guarded_push(room, second.contact.gain, pushed_once.responses["a"], config)
    )
    # Bounding its pessimistic motion by the efficiency of the first push (0.2) would have
    # allowed a push twice as long.
    eta = pushed_once.efficiency["a"]
    assert eta == pytest.approx(0.2)
    by_efficiency = room * second.contact.gain / _pessimistic(eta, 1, config)
    assert second.command.distance < 0.5 * by_efficiency
    # A slide in series with a hinge: no prior (metres per radian have no scale).
    mixed = _build(CHAIN_SDF.replace('name="b" type="revolute"', 'name="b" type="prismatic"'))
    assert drag_limit(mixed, {"a": 0.1, "b": 0.3}, "a", 1) == (math.inf, None)
    # A drawer's single slide: nothing in series, nothing limits it.
    drawer = _build(DRAWER_SDF)
    assert drag_limit(drawer, {"slide": 0.1}, "slide", 1) == (math.inf, None)
    with pytest.raises(ValueError, match="drag_safety"):
        TargetMpcConfig(drag_safety=0.5)


def test_the_longest_guarded_push_is_bounded_by_the_responses_seen():
    """The planar chain (session 15): pushes of 9.9 and 17.3 mm turned its joint 0.92 and
    4.41 deg: the free travel before contact comes first, and an efficiency read from a
    short push under-predicts a longer one."""
    from planning.target_mpc import longest_guarded_push

    config = TargetMpcConfig()
    gain = 0.137
    k = config.efficiency_bounds[1] / gain  # rad per m of further travel, at most
    allowed = math.radians(3.0)
    # Before any response: nothing moves before the modelled surface.
    assert longest_guarded_push(allowed, gain, (), config) == pytest.approx(allowed / k)
    short = (0.0099, math.radians(0.92))
    assert longest_guarded_push(allowed, gain, (short,), config) == pytest.approx(
        0.0099 + (allowed - short[1]) / k
    )
    # The bound holds for the response the chain showed next (17.3 mm, 4.41 deg): the
    # push the bound allows for 4.41 deg is no longer than 17.3 mm.
    assert longest_guarded_push(math.radians(4.41), gain, (short,), config) <= 0.0173
    # A response that moved more than allowed says nothing about shorter pushes; the
    # best of the others counts. A push that moved nothing (a stall) bounds from its end.
    far = (0.03, math.radians(10.0))
    stall = (0.008, 0.0)
    assert longest_guarded_push(allowed, gain, (far, stall), config) == pytest.approx(
        0.008 + allowed / k
    )
    # A motion against the push (noise) counts as none.
    assert longest_guarded_push(allowed, gain, ((0.01, -0.001),), config) == pytest.approx(
        0.01 + allowed / k
    )
    assert longest_guarded_push(math.inf, gain, (short,), config) == math.inf
    assert longest_guarded_push(0.0, gain, (), config) == 0.0
    with pytest.raises(ValueError, match="gain"):
        longest_guarded_push(allowed, 0.0, (), config)
    with pytest.raises(ValueError, match="motion"):
        longest_guarded_push(math.nan, gain, (), config)


def test_responses_are_recorded_only_for_re_perceived_pushes():
    chain = _build(CHAIN_SDF)
    q = {"a": 0.1, "b": 0.1}
    plan = plan_push(chain, q, {"a": 0.25, "b": 0.1})
    assert plan.status == "moving" and plan.unit_motion > 0
    seen = update_after_push(MpcState(), plan, {"a": 0.12, "b": 0.1})
    assert seen.responses == {"a": ((plan.command.distance, pytest.approx(0.02)),)}
    twice = update_after_push(seen, plan, {"a": 0.13, "b": 0.1})
    assert len(twice.responses["a"]) == 2
    blind = update_after_push(MpcState(), plan, {"a": 0.1, "b": 0.1}, observed=False)
    assert blind.responses == {}
    # The motion is counted the way the push drives the joint.
    down = plan_push(chain, {"a": 0.25, "b": 0.1}, {"a": 0.1, "b": 0.1})
    assert down.unit_motion < 0
    back = update_after_push(MpcState(), down, {"a": 0.24, "b": 0.1})
    assert back.responses["a"][0][1] == pytest.approx(0.01)


def test_a_drag_is_learned_only_from_a_push_that_moved_its_joint_a_tolerance():
    """The office door at tasks seed 2: a spurious slide's 1-2 mm of re-perception noise
    over a 0.95 deg push read as a drag that forbade every further push."""
    chain = _build(CHAIN_SDF)
    q = {"a": 0.1, "b": 0.1}
    plan = plan_push(chain, q, {"a": 0.25, "b": 0.1})
    assert plan.status == "moving" and plan.joint == "a" and plan.joint_type == "revolute"
    small = update_after_push(MpcState(), plan, {"a": 0.1 + math.radians(1.0), "b": 0.11})
    assert small.drag.get("a", {}) == {}
    large = update_after_push(MpcState(), plan, {"a": 0.1 + math.radians(4.0), "b": 0.08})
    assert large.drag["a"]["b"] == pytest.approx((-0.02 / math.radians(4.0),) * 2)
