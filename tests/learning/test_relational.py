"""Relational state, unification and the instance-based Q-function (thesis chapter 11)."""

import json

import numpy as np
import pytest

from learning.matching import match_graphs
from learning.qfunction import InstanceQFunction, QConfig
from learning.relational_state import (
    ACTIONS,
    RelationalState,
    discovery_reward,
    state_from_model,
)
from perception.evidence import DiscoveredBody, DiscoveredJoint, KinematicModel


def _body(i, length):
    points = np.zeros((5, 3))
    points[:, 0] = np.linspace(0.0, length, 5)
    points[:, 1] = np.linspace(0.0, 0.01, 5)
    return DiscoveredBody(id=i, points=points, feature_ids=np.arange(5) + 10 * i)


def _joint(a, b, kind):
    conf = {
        "rigid": [1, 0, 0, 0],
        "prismatic": [0, 1, 0, 0],
        "revolute": [0, 0, 1, 0],
        "disconnected": [0, 0, 0, 1],
    }[kind]
    axis = [0, 0, 1] if kind in ("revolute", "prismatic") else [np.nan] * 3
    point = [0, 0, 0] if kind == "revolute" else [np.nan] * 3
    return DiscoveredJoint(parent=a, child=b, type=kind, confidences=conf, axis=axis, point=point)


def test_scissors_notation_and_rigid_contraction():
    model = KinematicModel(
        bodies=(_body(0, 0.5), _body(1, 0.1), _body(2, 0.1), _body(3, 0.05)),
        joints=(_joint(1, 2, "revolute"), _joint(0, 1, "disconnected"), _joint(2, 3, "rigid")),
        root=0,
    )
    state = state_from_model(model)
    # Body 3 is rigidly attached to body 2: one link. The background is l_b.
    assert state.num_links == 3
    assert state.notation() == "D(l_b, R(L(s, f_1), L(s, f_2)))"  # as the thesis writes it
    assert state.background == 0
    assert state.props(0) == {"size": "l"}


def test_state_errors():
    with pytest.raises(ValueError, match="empty model"):
        state_from_model(KinematicModel(bodies=(), joints=()))
    with pytest.raises(ValueError, match="label R, P or D"):
        RelationalState.from_edges({0: {}, 1: {}}, [(0, 1, "X")])
    with pytest.raises(ValueError, match="link 5 is not in links"):
        RelationalState.from_edges({0: {}, 1: {}}, [(0, 5, "R")])


def test_reward_counts_links_properties_and_joints():
    one = RelationalState.from_edges({0: {"size": "s"}}, [])
    two = RelationalState.from_edges({0: {"size": "s"}, 1: {"size": "l"}}, [(0, 1, "R")])
    assert discovery_reward(None, one) == 2  # one link, one property
    assert discovery_reward(one, two) == 3  # one link, one property, one joint
    assert discovery_reward(two, two) == 0


def test_thesis_worked_example_binds_v3_to_f3():
    # Section 11.3.3.1: s_t = R(R(L(s, f1), L(l, f2)), L(l, f3)).
    current = RelationalState.from_edges(
        {1: {"size": "s"}, 2: {"size": "l"}, 3: {"size": "l"}}, [(1, 2, "R"), (2, 3, "R")]
    )
    stored = RelationalState.from_edges(
        {1: {"size": "s"}, 2: {"size": "s"}, 3: {"size": "s"}}, [(1, 2, "R"), (2, 3, "R")]
    )
    match = match_graphs(current.graph, stored.graph, ("size",))
    assert match.exact and match.dropped == 1  # the size had to be ignored
    assert match.mapping[3] == 3
    q = InstanceQFunction()
    q.update(stored, 3, "push_diag", 2.1)
    values = q.values(current)
    assert set(values) == {(3, "push_diag")}
    assert values[(3, "push_diag")].q == pytest.approx(2.1)


def test_partial_match_by_monomorphism_both_ways():
    chain3 = RelationalState.from_edges(
        {0: {"size": "l"}, 1: {"size": "s"}, 2: {"size": "l"}}, [(0, 1, "R"), (1, 2, "P")]
    )
    pair = RelationalState.from_edges({5: {"size": "s"}, 6: {"size": "l"}}, [(5, 6, "P")])
    # The pair is the chain before its revolute joint was found, and vice versa.
    m = match_graphs(chain3.graph, pair.graph, ("size",))
    assert not m.exact and m.mapping == {5: 1, 6: 2}
    m = match_graphs(pair.graph, chain3.graph, ("size",))
    assert not m.exact and m.mapping == {1: 5, 2: 6}
    # Joint labels must agree: a revolute pair does not match a prismatic pair.
    rpair = RelationalState.from_edges({0: {"size": "s"}, 1: {"size": "l"}}, [(0, 1, "R")])
    assert match_graphs(pair.graph, rpair.graph, ("size",), allow_partial=False) is None


def test_q_update_on_a_known_sequence():
    s = RelationalState.from_edges({0: {"size": "s"}, 1: {"size": "s"}}, [(0, 1, "R")])
    q = InstanceQFunction(config=QConfig(learning_rate=0.5))
    assert q.update(s, 1, "push_major", 4.0) == pytest.approx(4.0)  # new instance
    assert q.update(s, 1, "push_major", 0.0) == pytest.approx(2.0)
    assert q.update(s, 1, "push_major", 2.0) == pytest.approx(2.0)
    assert len(q.experiences) == 1
    # Renumbered but isomorphic: the same instance is updated.
    s2 = RelationalState.from_edges({7: {"size": "s"}, 9: {"size": "s"}}, [(9, 7, "R")])
    q.update(s2, 9, "pull_minor", 1.0)
    assert len(q.experiences) == 1
    # Discounted: r + gamma * max Q(s').
    qd = InstanceQFunction(config=QConfig(learning_rate=1.0, discount=0.5))
    qd.update(s, 0, "push_major", 3.0)
    assert qd.update(s, 1, "pull_major", 1.0, next_state=s) == pytest.approx(1.0 + 0.5 * 3.0)


def test_exploration_probability_and_choice():
    s = RelationalState.from_edges(
        {0: {"size": "s"}, 1: {"size": "s"}}, [(0, 1, "R")], background=0
    )
    q = InstanceQFunction()
    assert q.exploration_probability(s) == pytest.approx(1.0)
    for a in ACTIONS[:3]:
        q.update(s, 1, a, 1.0)
    assert q.exploration_probability(s) == pytest.approx(np.exp(-2.0 * 0.5))
    rng = np.random.default_rng(3)
    for a in ACTIONS[3:]:
        q.update(s, 1, a, 0.0)
    # All actions tried once: IE picks the best upper bounds (the rewarded ones);
    # never the background link.
    picks = {q.choose(s, rng) for _ in range(30)}
    assert {link for link, _, _ in picks} == {1}
    assert {a for _, a, _ in picks} <= set(ACTIONS[:3])
    assert not any(explored for _, _, explored in picks)
    with pytest.raises(ValueError, match="not links of the state"):
        q.choose(s, rng, links=[4])
    lone = RelationalState.from_edges({0: {}}, [], background=0)
    with pytest.raises(ValueError, match="no link to act on"):
        q.choose(lone, rng)


def test_save_load_round_trip_and_corrupt_files(tmp_path):
    s = RelationalState.from_edges({0: {"size": "s"}, 1: {"size": "l"}}, [(0, 1, "P")])
    q = InstanceQFunction(config=QConfig(discount=0.3))
    q.update(s, 0, "pull_diag", 2.5)
    path = tmp_path / "exp.json"
    q.save(path)
    back = InstanceQFunction.load(path)
    assert back.config == q.config
    assert back.values(s)[(0, "pull_diag")].q == pytest.approx(2.5)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        InstanceQFunction.load(bad)
    assert bad.read_text() == "{not json"
    foreign = tmp_path / "foreign.json"
    foreign.write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="not an ipm experience table"):
        InstanceQFunction.load(foreign)
    data = q.to_json()
    data["version"] = 99
    (tmp_path / "v.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="version 99"):
        InstanceQFunction.load(tmp_path / "v.json")
    data = q.to_json()
    data["experiences"][0]["values"][0][1] = "kick"
    (tmp_path / "m.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="malformed"):
        InstanceQFunction.load(tmp_path / "m.json")


def test_optimistic_interval_estimation_prefers_untried_over_unrewarded():
    """With the untried actions in IE at the widest interval, a state whose tried
    action earned nothing twice gets a new action; the thesis's IE repeats it."""
    s = RelationalState.from_edges(
        {0: {"size": "s"}, 1: {"size": "s"}}, [(0, 1, "P")], background=0
    )
    rng = np.random.default_rng(0)
    picks = {}
    for optimistic in (False, True):
        # beta so large that exploration never happens once anything is known.
        q = InstanceQFunction(config=QConfig(beta=1e9, optimistic_untried=optimistic))
        q.update(s, 1, "push_major", 0.0)
        q.update(s, 1, "push_major", 0.0)
        picks[optimistic] = {q.choose(s, rng)[1] for _ in range(20)}
    assert picks[False] == {"push_major"}
    assert "push_major" not in picks[True] and len(picks[True]) > 1
    # A rewarded action still beats the untried ones.
    q = InstanceQFunction(config=QConfig(beta=1e9, optimistic_untried=True))
    q.update(s, 1, "pull_diag", 3.0)
    assert {q.choose(s, rng)[1] for _ in range(10)} == {"pull_diag"}


def test_phi_comes_from_the_best_partial_match():
    """Thesis 11.3.3: with no exact match, the closest partial match gives the values
    (instantiated through it) and phi, the share of actions with experience."""
    small = RelationalState.from_edges(
        {0: {"size": "s"}, 1: {"size": "s"}}, [(0, 1, "R")], background=0
    )
    big = RelationalState.from_edges(
        {0: {"size": "s"}, 1: {"size": "s"}, 2: {"size": "l"}},
        [(0, 1, "R"), (1, 2, "P")],
        background=0,
    )
    q = InstanceQFunction()
    for a in ACTIONS:
        q.update(small, 1, a, 1.0)
    found = q._lookup(big)
    assert found is not None and not found[1].exact
    vals = q.values(big)
    assert {link for link, _ in vals} == {1}  # the stored link 1 binds to link 1
    # 6 of the 12 actions on links 1 and 2 have experience: phi = 1/2.
    assert q.exploration_probability(big) == pytest.approx(np.exp(-2.0 * 0.5))
