"""benchmarks/push_primitives.py: the per-object summary and its goal."""

import pytest

from benchmarks.push_primitives import MAX_FORCE_RATIO, object_summary


def _row(link, success, force, cap=15.0):
    return dict(link=link, success=success, force=force, cap=cap)


def test_goal_needs_a_success_on_every_link_and_no_push_over_the_force_bound():
    ok = [_row("a", False, 9.0), _row("a", True, 3.0), _row("b", True, 10.0)]
    assert object_summary(ok) == ("2/2", pytest.approx(10.0 / 15.0), True)
    # A failed push over the bound fails the goal even though every link moved.
    over = ok + [_row("b", False, 1.2 * 15.0)]
    frac, worst, met = object_summary(over)
    assert (frac, met) == ("2/2", False)
    assert worst == pytest.approx(1.2) and worst > MAX_FORCE_RATIO
    # At the bound it is met; a link without a success fails it.
    assert object_summary(ok + [_row("b", False, MAX_FORCE_RATIO * 15.0)])[2]
    assert object_summary(ok + [_row("c", False, 1.0)]) == ("2/3", pytest.approx(2 / 3), False)
    assert object_summary([]) == ("0/0", 0.0, True)
