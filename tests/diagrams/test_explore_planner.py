"""``ipm explore --planner random|learned [--experience FILE]``: arguments and wiring."""

import argparse

import pytest

from diagrams import cli
from diagrams import explore as ex
from learning.qfunction import InstanceQFunction
from learning.relational_state import RelationalState
from systems.relational_planner import RelationalPlanner


def _experience(path):
    q = InstanceQFunction()
    s = RelationalState.from_edges({0: {"size": "s"}, 1: {"size": "s"}}, [(0, 1, "R")])
    q.update(s, 1, "push_major", 2.0)
    q.save(path)
    return path


def test_make_planner(tmp_path):
    assert ex.make_planner("random") is None  # the diagram's seeded random planner
    fresh = ex.make_planner("learned", seed=3)
    assert isinstance(fresh, RelationalPlanner) and not fresh.policy.q.experiences
    primed = ex.make_planner("learned", experience=_experience(tmp_path / "e.json"))
    assert len(primed.policy.q.experiences) == 1
    with pytest.raises(ValueError, match="needs --planner learned"):
        ex.make_planner("random", experience=tmp_path / "e.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="--experience: experience file"):
        ex.make_planner("learned", experience=bad)
    assert bad.read_text() == "{not json"  # left untouched
    with pytest.raises(ValueError, match="--planner"):
        ex.make_planner("greedy")


def _args(tmp_path, *extra):
    parser = argparse.ArgumentParser()
    ex.add_arguments(parser)
    return parser.parse_args(
        ["--object", "scissors", "--no-replay", "--out", str(tmp_path / "out"), *extra]
    )


def test_arguments(tmp_path, capsys):
    args = _args(tmp_path)
    assert args.planner == "random" and args.experience is None
    args = _args(tmp_path, "--planner", "learned", "--experience", "x.json")
    assert args.planner == "learned" and args.experience == "x.json"
    out = tmp_path / "o"
    status = cli.main(["explore", "--object", "scissors", "--experience", "x", "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2 and "--experience" in err and "Traceback" not in err
    assert not out.exists()
    with pytest.raises(SystemExit):
        _args(tmp_path, "--planner", "greedy")


class _Stop(Exception):
    pass


@pytest.mark.parametrize("planner", ["random", "learned"])
def test_the_planner_goes_into_the_diagram(tmp_path, monkeypatch, planner):
    import diagrams.interactive_perception as ip

    seen = {}

    def build(scenario, *, config=None, planner=None, meshcat=None):
        seen["planner"] = planner
        raise _Stop

    monkeypatch.setattr(ip, "build_interactive_perception", build)
    extra = ["--planner", planner]
    if planner == "learned":
        extra += ["--experience", str(_experience(tmp_path / "e.json"))]
    with pytest.raises(_Stop):
        ex.run(_args(tmp_path, *extra))
    if planner == "random":
        assert seen["planner"] is None
    else:
        assert isinstance(seen["planner"], RelationalPlanner)
        assert len(seen["planner"].policy.q.experiences) == 1
    assert not (tmp_path / "out").exists()  # a failed run leaves nothing
