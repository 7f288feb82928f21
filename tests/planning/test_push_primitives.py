"""Tests of the six push/pull primitives on synthetic link point sets."""

import numpy as np
import pytest

from perception.evidence import PushCommand
from planning.push_primitives import (
    ACTIONS,
    PushPrimitiveConfig,
    find_hook,
    link_axes_in_plane,
    push_primitive,
    push_primitives,
)


def _rectangle(centre, yaw, length, width, height, n, rng):
    """Points filling a box lying on the table (z in [0, height])."""
    local = rng.uniform(-0.5, 0.5, size=(n, 3)) * [length, width, height]
    local[:, 2] += height / 2
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return local @ R.T + np.asarray(centre, dtype=float)


def _angle_between_lines(a, b):
    return np.degrees(np.arccos(min(1.0, abs(float(a @ b)))))


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, -65.0, 90.0])
def test_axes_of_a_rotated_rectangle(yaw_deg):
    rng = np.random.default_rng(0)
    yaw = np.radians(yaw_deg)
    pts = _rectangle((0.6, 0.1, 0.0), yaw, 0.20, 0.05, 0.01, 2000, rng)
    axes = link_axes_in_plane(pts)
    true_major = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    assert _angle_between_lines(axes.major_W, true_major) < 2.0
    assert abs(axes.major_W @ axes.minor_W) < 1e-9
    np.testing.assert_allclose(axes.centre_W, [0.6, 0.1, 0.0], atol=0.005)
    # Signed away from the arm at the origin.
    assert axes.major_W @ axes.centre_W >= 0
    assert axes.minor_W @ axes.centre_W >= 0
    assert axes.height == pytest.approx(0.01, abs=0.001)


def test_six_actions_on_an_axis_aligned_rectangle():
    rng = np.random.default_rng(1)
    # 20 cm along x, 4 cm along y, centred on (0.6, 0): major axis = x, away = +x.
    pts = _rectangle((0.6, 0.0, 0.0), 0.0, 0.20, 0.04, 0.01, 4000, rng)
    cmds = push_primitives(pts, link=3)
    assert [c.action for c in cmds] == list(ACTIONS)
    assert all(isinstance(c, PushCommand) and c.link == 3 for c in cmds)
    by = {c.action: c for c in cmds}
    # Push along the major axis: away from the arm (+x), contact at the near end x = 0.5.
    np.testing.assert_allclose(by["push_major"].direction_W, [1, 0, 0], atol=0.01)
    np.testing.assert_allclose(by["push_major"].contact_point_W[:2], [0.5, 0.0], atol=0.006)
    # Pull along the major axis: toward the arm (-x), contact at the far end x = 0.7.
    np.testing.assert_allclose(by["pull_major"].direction_W, [-1, 0, 0], atol=0.01)
    np.testing.assert_allclose(by["pull_major"].contact_point_W[:2], [0.7, 0.0], atol=0.006)
    # Minor axis: +-y, contact on the long side at y = -+0.02.
    assert abs(by["push_minor"].direction_W[1]) == pytest.approx(1.0, abs=0.01)
    y_side = by["push_minor"].contact_point_W[1]
    assert y_side == pytest.approx(-0.02 * np.sign(by["push_minor"].direction_W[1]), abs=0.004)
    # Diagonals at 45 degrees to the axes, pull opposite to push.
    for name in ("push_diag", "pull_diag"):
        d = by[name].direction_W
        assert _angle_between_lines(d, np.array([1.0, 0, 0])) == pytest.approx(45.0, abs=2.0)
    np.testing.assert_allclose(by["pull_diag"].direction_W, -by["push_diag"].direction_W)
    assert by["push_diag"].direction_W[0] > 0
    for c in cmds:
        # In the table plane, at the minimum contact height (the link is only 1 cm tall).
        assert abs(c.direction_W[2]) < 1e-12
        assert c.contact_point_W[2] == pytest.approx(PushPrimitiveConfig().min_contact_height)
        # The contact is behind the link centre along the direction: the link is in front.
        assert (np.array([0.6, 0.0, 0.0]) - c.contact_point_W) @ c.direction_W > 0


def test_contact_height_follows_a_tall_link():
    rng = np.random.default_rng(2)
    pts = _rectangle((0.5, 0.2, 0.0), 0.3, 0.15, 0.10, 0.12, 3000, rng)
    cmd = push_primitive(pts, "push_major")
    assert cmd.contact_point_W[2] == pytest.approx(0.06, abs=0.004)


def test_contact_is_on_a_raised_link():
    rng = np.random.default_rng(6)
    # A flap from 12 to 24 cm above the table (standing on a box): touch it at 18 cm.
    pts = _rectangle((0.5, 0.1, 0.12), 0.0, 0.15, 0.01, 0.12, 3000, rng)
    cmd = push_primitive(pts, "push_minor")
    assert cmd.contact_point_W[2] == pytest.approx(0.18, abs=0.005)


def test_noise_and_outliers_do_not_move_the_answer():
    rng = np.random.default_rng(3)
    yaw = np.radians(20.0)
    pts = _rectangle((0.6, -0.1, 0.0), yaw, 0.25, 0.05, 0.01, 3000, rng)
    pts = pts + rng.normal(scale=0.002, size=pts.shape)
    outliers = rng.uniform([-0.5, -1.0, 0.0], [1.5, 1.0, 0.3], size=(60, 3))
    noisy = np.vstack([pts, outliers])
    clean = push_primitives(pts)
    dirty = push_primitives(noisy)
    for a, b in zip(clean, dirty, strict=True):
        assert _angle_between_lines(a.direction_W, b.direction_W) < 3.0
        assert np.linalg.norm(a.contact_point_W - b.contact_point_W) < 0.01
    major = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    push_major = dirty[ACTIONS.index("push_major")]
    assert _angle_between_lines(push_major.direction_W, major) < 3.0
    # Near end of the link along the major axis.
    near_end = np.array([0.6, -0.1, 0.0]) - 0.125 * major
    assert np.linalg.norm(push_major.contact_point_W[:2] - near_end[:2]) < 0.01


def test_thin_collinear_link_is_fine():
    t = np.linspace(-0.1, 0.1, 50)
    pts = np.stack([0.6 + t * np.cos(0.4), t * np.sin(0.4), np.full_like(t, 0.005)], axis=1)
    cmds = push_primitives(pts)
    minor = cmds[ACTIONS.index("push_minor")]
    assert abs(minor.direction_W @ np.array([np.cos(0.4), np.sin(0.4), 0])) < 1e-6
    # A line has no width: the contact on the minor axis is at the line itself (the centre).
    np.testing.assert_allclose(minor.contact_point_W[:2], [0.6, 0.0], atol=1e-6)


def test_tilted_table_normal():
    rng = np.random.default_rng(4)
    pts = _rectangle((0.0, 0.0, 0.0), 0.0, 0.2, 0.04, 0.01, 1000, rng)
    # The "table" is the plane x = 0.5 here, normal +x: all directions must lie in it.
    R = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=float)
    pts_t = pts @ R.T + [0.5, 0.3, 0.0]
    for c in push_primitives(pts_t, table_normal_W=(1, 0, 0), table_point_W=(0.5, 0, 0)):
        assert abs(c.direction_W[0]) < 1e-9
        assert c.contact_point_W[0] == pytest.approx(0.5 + PushPrimitiveConfig().min_contact_height)


def test_config_values_reach_the_command():
    rng = np.random.default_rng(5)
    pts = _rectangle((0.6, 0.0, 0.0), 0.0, 0.2, 0.04, 0.01, 500, rng)
    cmd = push_primitive(pts, "pull_minor", config=PushPrimitiveConfig(distance=0.08, max_force=7))
    assert cmd.distance == 0.08 and cmd.max_force == 7.0 and cmd.action == "pull_minor"


@pytest.mark.parametrize(
    "points, match",
    [
        (np.zeros((2, 3)), "at least 3"),
        (np.zeros((5, 2)), "shape"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0]]), "finite"),
        (np.tile([0.6, 0.0, 0.01], (10, 1)), "same place"),
        (np.array([[0.6, 0, 0], [0.6, 0, 0.1], [0.6, 0, 0.2]]), "same place"),
    ],
)
def test_bad_points_raise(points, match):
    with pytest.raises(ValueError, match=match):
        push_primitives(points)


def test_bad_arguments_raise():
    pts = np.array([[0.5, 0, 0], [0.7, 0, 0], [0.6, 0.02, 0]])
    with pytest.raises(ValueError, match="action"):
        push_primitive(pts, "poke")
    with pytest.raises(ValueError, match="table_normal_W"):
        push_primitives(pts, table_normal_W=(0, 0, 0))
    with pytest.raises(ValueError, match="distance"):
        PushPrimitiveConfig(distance=-1)


def _box_surface(centre, size, spacing=0.004):
    """Points on the surface of an axis-aligned box, about ``spacing`` apart."""
    axes = [np.linspace(-s / 2, s / 2, max(2, int(np.ceil(s / spacing)) + 1)) for s in size]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on_surface = np.any(np.isclose(np.abs(grid), np.asarray(size) / 2), axis=1)
    return grid[on_surface] + np.asarray(centre, dtype=float)


def _drawer_front(bar_z=0.08, standoff=0.045, vertical=False):
    """A drawer front (its face at y = 0.1, facing -y) with a bar handle on standoffs.

    Returns the points and the middle of the gap between the bar and the face.
    """
    face = _box_surface((0.6, 0.1075, 0.08), (0.27, 0.015, 0.1))
    bar_y = 0.1 - standoff - 0.006
    if vertical:
        parts = [_box_surface((0.6, bar_y, bar_z), (0.012, 0.012, 0.09))]
        ends = [(0.6, 0.1 - standoff / 2, bar_z + s * 0.039) for s in (-1, 1)]
    else:
        parts = [_box_surface((0.6, bar_y, bar_z), (0.09, 0.012, 0.012))]
        ends = [(0.6 + s * 0.039, 0.1 - standoff / 2, bar_z) for s in (-1, 1)]
    parts += [_box_surface(e, (0.012, standoff, 0.012)) for e in ends]
    return np.vstack([face, *parts]), np.array([0.6, 0.1 - standoff / 2, bar_z])


def test_pull_hooks_a_bar_handle_from_behind():
    pts, gap_middle = _drawer_front()
    config = PushPrimitiveConfig()
    hook = find_hook(pts, (0.0, -1.0, 0.0), config=config)
    assert hook is not None
    # In the gap between the bar and the face, at the bar's height, near its middle.
    np.testing.assert_allclose(hook.centre_W[:2], gap_middle[:2], atol=0.004)
    assert abs(hook.centre_W[2] - gap_middle[2]) < config.fingertip_radius * 0.7
    assert hook.gap >= 0.0 and hook.bar_points >= config.hook_min_points
    # The pull toward -y (toward the arm from a link at y > 0) uses it: the controller's
    # pre-push point (contact - (radius + offset) * d) is the middle of the gap.
    cmd = push_primitive(pts, "pull_minor", config=config)
    d = cmd.direction_W
    np.testing.assert_allclose(d, [0, -1, 0], atol=0.02)
    pre = cmd.contact_point_W - (config.fingertip_radius + config.pre_push_offset) * d
    np.testing.assert_allclose(pre, hook.centre_W, atol=1e-9)
    # Without hooks the pull goes to the far side of the link (behind the face).
    far = push_primitive(pts, "pull_minor", config=PushPrimitiveConfig(hooks=False))
    assert far.contact_point_W[1] > 0.11
    # A push never hooks.
    push = push_primitive(pts, "push_minor", config=config)
    assert push.contact_point_W[1] < gap_middle[1] - 0.02


def test_a_hook_is_free_of_the_other_links_too():
    pts, gap_middle = _drawer_front()
    free = find_hook(pts, (0.0, -1.0, 0.0))
    assert free is not None
    # An open drawer above the handle (another link): the fingertip cannot descend there.
    above = _box_surface((0.6, 0.05, 0.16), (0.27, 0.14, 0.02))
    assert find_hook(pts, (0.0, -1.0, 0.0), obstacles_W=above) is None
    # Nor where another link fills the gap.
    inside = _box_surface(gap_middle, (0.1, 0.01, 0.01))
    assert find_hook(pts, (0.0, -1.0, 0.0), obstacles_W=inside) is None
    # Far away, or none at all, an obstacle changes nothing.
    far = _box_surface((0.2, -0.3, 0.05), (0.05, 0.05, 0.1))
    hook = find_hook(pts, (0.0, -1.0, 0.0), obstacles_W=far)
    np.testing.assert_allclose(hook.centre_W, free.centre_W)
    np.testing.assert_allclose(
        find_hook(pts, (0.0, -1.0, 0.0), obstacles_W=np.zeros((0, 3))).centre_W, free.centre_W
    )
    # The pull without a hook goes to the far side; the command carries on.
    cmd = push_primitive(pts, "pull_minor", obstacles_W=above)
    assert cmd.contact_point_W[1] > 0.11
    with pytest.raises(ValueError, match="obstacles_W"):
        find_hook(pts, (0.0, -1.0, 0.0), obstacles_W=np.zeros((3, 2)))


def test_no_hook_without_a_gap_open_from_above():
    # A vertical bar: its upper standoff closes the gap from above.
    pts, _ = _drawer_front(vertical=True)
    assert find_hook(pts, (0.0, -1.0, 0.0)) is None
    # A standoff too short for the fingertip sphere.
    pts, _ = _drawer_front(standoff=0.02)
    assert find_hook(pts, (0.0, -1.0, 0.0)) is None
    # A bar so far in front of the face that the face is out of reach behind the sphere.
    pts, _ = _drawer_front(standoff=0.15)
    assert find_hook(pts, (0.0, -1.0, 0.0)) is None
    # A closed box (its top covers any space inside) and a flat link on the table.
    assert find_hook(_box_surface((0.6, 0.1, 0.06), (0.2, 0.1, 0.12)), (0, -1, 0)) is None
    flat = _box_surface((0.6, 0.0, 0.005), (0.2, 0.05, 0.01))
    assert find_hook(flat, (-1.0, 0.0, 0.0)) is None
    with pytest.raises(ValueError, match="direction_W"):
        find_hook(flat, (0.0, 0.0, 1.0))


def test_contact_height_is_the_links_height_where_it_is_touched():
    # A plate tilted back like an open laptop screen: from z = 0.02 at y = 0.10 up to
    # z = 0.20 at y = 0.18, 20 cm wide along x.
    u, x = np.meshgrid(np.linspace(0, 1, 60), np.linspace(0.5, 0.7, 40))
    pts = np.stack([x.ravel(), 0.10 + 0.08 * u.ravel(), 0.02 + 0.18 * u.ravel()], axis=1)
    config = PushPrimitiveConfig()
    pull = push_primitive(pts, "pull_minor", config=config)
    push = push_primitive(pts, "push_minor", config=config)
    np.testing.assert_allclose(pull.direction_W, [0, -1, 0], atol=0.01)
    # Pulled from its far, high edge at the middle of the top few centimetres of it...
    assert pull.contact_point_W[1] > 0.17
    # (the points within contact_depth of the far edge span z from `low` to 0.20 m).
    low = 0.02 + 0.18 * (1.0 - config.contact_depth / 0.08)
    assert pull.contact_point_W[2] == pytest.approx(0.5 * (low + 0.20), abs=0.01)
    # ... and pushed from its near, low edge near the bottom (not at the mean 0.11 m).
    assert push.contact_point_W[2] < 0.06
