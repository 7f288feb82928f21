"""Tests of planning/clearance.py."""

import numpy as np
import pytest

from planning.clearance import transit_height


def _leaf():
    """An office door's leaf 30 cm tall, open 55 degrees about a hinge at (0.49, 0.1)."""
    s = np.linspace(0.0, 0.22, 23)
    z = np.linspace(0.005, 0.305, 31)
    u = np.array([np.cos(np.radians(55)), np.sin(np.radians(55))])
    S, Z = np.meshgrid(s, z)
    xy = np.array([0.49, 0.1]) + S.reshape(-1, 1) * u
    return np.column_stack([xy, Z.reshape(-1)])


def test_the_default_corridor_sees_a_leaf_top_shown_only_beside_the_crossing():
    """The parked arm hides the leaf next to the crossing: only its lower part there, and
    its top 8-10 cm away, are seen (office door seed 0 of benchmarks/tasks.py)."""
    from systems.push_controller import PushControllerConfig

    leaf = _leaf()
    start, hover = np.array([0.654, 0.244, 0.096]), np.array([0.579, 0.276, 0.117])
    a, b = start[:2], hover[:2]
    rel = leaf[:, :2] - a
    s = np.clip(rel @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    distance = np.linalg.norm(rel - s[:, None] * (b - a), axis=1)
    seen = leaf[(leaf[:, 2] < 0.19) | (distance > 0.08)]
    config = PushControllerConfig()
    z = transit_height(
        seen, start, hover, corridor=config.transit_corridor, clearance=config.transit_clearance
    )
    assert z - config.fingertip_radius > 0.305  # the fingertip passes over the leaf's top
    assert transit_height(seen, start, hover, corridor=0.05, clearance=0.05) < 0.305


def test_crossing_the_open_door_leaf_rises_above_its_top():
    leaf = _leaf()
    # From in front of the leaf (where the last push left the fingertip) to behind it.
    start, hover = np.array([0.654, 0.244, 0.096]), np.array([0.579, 0.276, 0.117])
    assert transit_height(leaf, start, hover, corridor=0.05, clearance=0.05) == pytest.approx(0.355)
    # Away from the leaf: nothing in the corridor.
    far = np.array([0.3, -0.3, 0.1])
    assert transit_height(leaf, far, far + [0.05, 0.0, 0.0], corridor=0.05, clearance=0.05) is None
    # A point exactly at the corridor's width counts; a hair beyond does not.
    p = np.array([[0.4, 0.05, 0.2]])
    assert transit_height(p, [0.3, 0.0, 0.1], [0.5, 0.0, 0.1], corridor=0.05, clearance=0.0) == (
        pytest.approx(0.2)
    )
    assert (
        transit_height(p, [0.3, 0.0, 0.1], [0.5, 0.0, 0.1], corridor=0.049, clearance=0.0) is None
    )
    # Start and goal at one place: a disc around it.
    assert transit_height(p, [0.4, 0.0, 0.1], [0.4, 0.0, 0.3], corridor=0.06, clearance=0.0) == (
        pytest.approx(0.2)
    )
    assert transit_height(np.zeros((0, 3)), start, hover, corridor=0.05, clearance=0.05) is None


def test_bad_input():
    with pytest.raises(ValueError, match="corridor"):
        transit_height(_leaf(), [0, 0, 0], [1, 0, 0], corridor=0.0, clearance=0.05)
    with pytest.raises(ValueError, match="clearance"):
        transit_height(_leaf(), [0, 0, 0], [1, 0, 0], corridor=0.05, clearance=-1.0)
    with pytest.raises(ValueError, match="p_from_W"):
        transit_height(_leaf(), [0, 0], [1, 0, 0], corridor=0.05, clearance=0.05)
    with pytest.raises(ValueError, match="points_W"):
        transit_height([[np.nan, 0, 0]], [0, 0, 0], [1, 0, 0], corridor=0.05, clearance=0.05)
