"""The drag-guard benchmark's analytic chain: the planner's guard keeps both joints within
their observed range plus margin where the unguarded planner does not (a few seeds)."""

import dataclasses
import math

import pytest

from benchmarks import drag_guard
from planning.target_mpc import TargetMpcConfig


@pytest.fixture(scope="module")
def chain():
    return drag_guard.chain_model()


def test_the_chain_model_has_two_joints_in_series(chain):
    assert set(chain.joints) == {"a", "b"}
    assert chain.ancestor_joints("body_2") == ["b", "a"]
    assert chain.joints["a"].upper == pytest.approx(math.radians(30.0))


def test_the_guard_keeps_the_range_where_no_guard_does_not(chain):
    physics = drag_guard.Physics()
    config = TargetMpcConfig()
    guarded = [drag_guard.run_trial(chain, config, physics, s, 24) for s in range(4)]
    assert all(t["overshoot"] == 0.0 for t in guarded), guarded
    assert sum(t["success"] for t in guarded) >= 3, guarded
    free = dataclasses.replace(config, drag_guard=False)
    unguarded = [drag_guard.run_trial(chain, free, physics, s, 24) for s in range(4)]
    assert max(t["overshoot"] for t in unguarded) > math.radians(0.5), unguarded


def test_bad_arguments_exit_with_one_line(capsys):
    for argv, name in (
        (["--free-mm", "8", "--trials", "1"], "--free-mm: expected LOW,HIGH"),
        (["--drag", "0.8,0.4"], "--drag: expected 0 <= LOW <= HIGH"),
        (["--budgets", "0"], "--budgets"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            drag_guard.main(argv)
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert name in err and "Traceback" not in err


def test_main_prints_the_table(capsys):
    assert drag_guard.main(["--trials", "2", "--budgets", "8"]) == 0
    out = capsys.readouterr().out
    assert "no drag guard" in out and "overshooting trials" in out
