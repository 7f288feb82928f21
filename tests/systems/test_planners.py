"""Tests of the planner slot (systems.planners): PlannerSystem and the RandomPlanner."""

import numpy as np
import pytest

from perception.evidence import DiscoveredBody, DiscoveredJoint, KinematicModel, PushCommand
from planning.push_primitives import ACTIONS
from systems.planners import (
    PlannerSystem,
    RandomPlanner,
    RandomPlannerConfig,
    candidate_links,
    random_push,
)


def _box(center, size=(0.1, 0.04, 0.01), n=200, seed=0):
    rng = np.random.default_rng(seed)
    return np.asarray(center) + (rng.random((n, 3)) - 0.5) * np.asarray(size)


def _model(static_ids=(0,), moving_ids=(1, 2)):
    bodies = [
        DiscoveredBody(
            id=i,
            points=_box((0.6, 0.1 * i, 0.005)),
            feature_ids=np.full(200, -1),
            static=i in static_ids,
        )
        for i in (*static_ids, *moving_ids)
    ]
    joints = [
        DiscoveredJoint(
            parent=static_ids[0],
            child=i,
            type="revolute",
            confidences=[0, 0, 1, 0],
            axis=[0, 0, 1],
            point=[0.6, 0.0, 0.0],
        )
        for i in moving_ids
    ]
    return KinematicModel(
        bodies=tuple(bodies), joints=tuple(joints), root=static_ids[0], frame="world"
    )


def _links():
    return {0: _box((0.6, 0.0, 0.005)), 1: _box((0.6, 0.1, 0.005)), 2: _box((0.7, -0.1, 0.005))}


def _eval(planner, model, links, k):
    ctx = planner.CreateDefaultContext()
    planner.GetInputPort("kinematic_model").FixValue(ctx, model)
    planner.GetInputPort("link_points_W").FixValue(ctx, links)
    planner.GetInputPort("interaction").FixValue(ctx, k)
    return planner.GetOutputPort("command").Eval(ctx)


def test_same_seed_and_interaction_give_the_same_push():
    model, links = _model(), _links()
    a = _eval(RandomPlanner(config=RandomPlannerConfig(seed=4)), model, links, 3)
    b = _eval(RandomPlanner(config=RandomPlannerConfig(seed=4)), model, links, 3)
    assert isinstance(a, PushCommand)
    assert (a.link, a.action) == (b.link, b.action)
    assert np.allclose(a.contact_point_W, b.contact_point_W)


def test_choices_are_uniform_over_links_and_the_six_primitives():
    model, links = _model(), _links()
    picks = [random_push(model, links, k, config=RandomPlannerConfig(seed=1)) for k in range(300)]
    # The static body's part on the object is a link too (an unopened drawer is in it).
    link_counts = {i: sum(p.link == i for p in picks) for i in links}
    assert min(link_counts.values()) > 300 / 3 * 0.7
    counts = {a: sum(p.action == a for p in picks) for a in ACTIONS}
    assert set(counts) == set(ACTIONS)
    assert min(counts.values()) > 300 / 6 * 0.5  # every primitive drawn about equally
    # A different seed gives a different sequence.
    other = [random_push(model, links, k, config=RandomPlannerConfig(seed=2)) for k in range(30)]
    assert [(p.link, p.action) for p in other] != [(p.link, p.action) for p in picks[:30]]


def test_push_is_aimed_at_the_chosen_link():
    model, links = _model(), _links()
    for k in range(12):
        c = random_push(model, links, k)
        pts = links[c.link]
        # The contact point lies on the link's footprint (within a few mm of its points).
        d = np.min(np.linalg.norm(pts[:, :2] - c.contact_point_W[:2], axis=1))
        assert d < 0.01
        assert abs(c.direction_W[2]) < 1e-9  # in the table plane


def test_the_other_links_are_obstacles_for_a_pulls_hook():
    from tests.planning.test_push_primitives import _box_surface, _drawer_front

    front, gap = _drawer_front()
    above = _box_surface((0.6, 0.05, 0.16), (0.27, 0.14, 0.02))  # an open drawer above
    empty = KinematicModel(bodies=(), joints=(), ok=False, message="no model yet")
    config = RandomPlannerConfig(seed=0)
    picks = [(k, random_push(empty, {0: front, 1: above}, k, config=config)) for k in range(60)]
    k, pull = next((k, c) for k, c in picks if c.link == 0 and c.action == "pull_minor")
    # The same draw without the other link hooks the handle; with it, the far side.
    alone = random_push(empty, {0: front, 5: above + [1.0, 1.0, 0.0]}, k, config=config)
    assert alone.link == 0 and alone.action == "pull_minor"
    assert alone.contact_point_W[1] < gap[1] + 0.02
    assert pull.contact_point_W[1] > 0.11


def test_no_model_pushes_any_link_and_no_links_gives_none():
    empty = KinematicModel(bodies=(), joints=(), ok=False, message="no model yet")
    assert candidate_links(empty, {0: _box((0.6, 0, 0))}) == [0]
    assert random_push(empty, {}, 0) is None
    assert random_push(empty, {0: np.zeros((2, 3))}, 0) is None  # too few points
    planner = RandomPlanner()
    assert _eval(planner, empty, {}, 0) is None
    assert planner.last_message == "no link to push"


def test_movable_only_leaves_out_the_static_body():
    model, links = _model(), _links()
    config = RandomPlannerConfig(seed=1, movable_only=True)
    picks = [random_push(model, links, k, config=config) for k in range(60)]
    assert {p.link for p in picks} == {1, 2}


def test_only_static_links_are_still_pushed():
    model = _model(static_ids=(0,), moving_ids=())
    links = {0: _box((0.6, 0.0, 0.005))}
    assert random_push(model, links, 0).link == 0


def test_plannersystem_takes_any_policy_and_reports_its_errors():
    seen = []

    def policy(model, links, k):
        seen.append((model.ok, sorted(links), k))
        if k == 1:
            raise ValueError("degenerate link")
        return PushCommand(contact_point_W=[0.6, 0, 0.02], direction_W=[1, 0, 0], distance=0.05)

    planner = PlannerSystem(policy)
    assert isinstance(_eval(planner, _model(), _links(), 0), PushCommand)
    assert _eval(planner, _model(), _links(), 1) is None
    assert "degenerate link" in planner.last_message
    assert seen[0] == (True, [0, 1, 2], 0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="policy"):
        PlannerSystem(3)
    with pytest.raises(ValueError, match="seed"):
        RandomPlannerConfig(seed=-1)
    with pytest.raises(ValueError, match="min_link_points"):
        RandomPlannerConfig(min_link_points=1)
    with pytest.raises(ValueError, match="config"):
        RandomPlanner(config="x")
    with pytest.raises(ValueError, match="interaction"):
        random_push(_model(), _links(), -1)


# --- the push history: pushes that moved nothing ----------------------------------------


def _futile(link_points, action="push_major", link=0):
    from perception.evidence import PushOutcome
    from planning.push_primitives import push_primitive

    return PushOutcome(command=push_primitive(link_points, action, link=link), moved=False)


def test_a_link_a_push_did_not_move_is_drawn_less_often():
    from perception.evidence import PushOutcome

    empty = KinematicModel(bodies=(), joints=(), ok=False)
    links = _links()
    config = RandomPlannerConfig(seed=3)
    history = (_futile(links[0]),)
    picks = [random_push(empty, links, k, history, config=config).link for k in range(300)]
    share = picks.count(0) / len(picks)
    # Weights 0.2 : 1 : 1, so about 0.09 (uniform would be a third).
    assert 0.03 < share < 0.17
    assert set(picks) == {0, 1, 2}
    # A push that moved something is no evidence against its link.
    moved = (PushOutcome(command=history[0].command, moved=True),)
    picks = [random_push(empty, links, k, moved, config=config).link for k in range(300)]
    assert 0.25 < picks.count(0) / len(picks) < 0.42


def test_the_same_futile_push_is_not_repeated_while_another_is_left():
    from systems.planners import repeats_futile_push

    empty = KinematicModel(bodies=(), joints=(), ok=False)
    links = {0: _box((0.6, 0.0, 0.005))}
    history = (_futile(links[0], "push_major"),)
    config = RandomPlannerConfig(seed=5)
    picks = [random_push(empty, links, k, history, config=config) for k in range(80)]
    assert not any(repeats_futile_push(c, history, radius=config.repeat_radius) for c in picks)
    assert "push_major" not in {c.action for c in picks}
    assert len({c.action for c in picks}) >= 4
    # Every primitive repeats a futile push: the planner still pushes (uniform).
    from planning.push_primitives import push_primitives

    everything = tuple(_futile(links[0], a) for a in [c.action for c in push_primitives(links[0])])
    c = random_push(empty, links, 0, everything, config=config)
    assert c is not None and c.link == 0


def test_repeats_futile_push_needs_the_same_place_and_a_similar_direction():
    from perception.evidence import PushOutcome
    from systems.planners import repeats_futile_push

    c = PushCommand(contact_point_W=[0.6, 0.0, 0.02], direction_W=[1, 0, 0], distance=0.05)
    near = PushCommand(contact_point_W=[0.62, 0.0, 0.02], direction_W=[1, 0.2, 0], distance=0.05)
    far = PushCommand(contact_point_W=[0.65, 0.0, 0.02], direction_W=[1, 0, 0], distance=0.05)
    back = PushCommand(contact_point_W=[0.6, 0.0, 0.02], direction_W=[-1, 0, 0], distance=0.05)
    h = (PushOutcome(command=c, moved=False),)
    assert repeats_futile_push(near, h)
    assert not repeats_futile_push(far, h)
    assert not repeats_futile_push(back, h)
    assert not repeats_futile_push(near, (PushOutcome(command=c, moved=True),))


def test_the_random_planner_reads_the_push_history_port():
    links = {0: _box((0.6, 0.0, 0.005))}
    empty = KinematicModel(bodies=(), joints=(), ok=False)
    planner = RandomPlanner(config=RandomPlannerConfig(seed=5))
    history = (_futile(links[0], "push_major"),)
    for k in range(20):
        ctx = planner.CreateDefaultContext()
        planner.GetInputPort("kinematic_model").FixValue(ctx, empty)
        planner.GetInputPort("link_points_W").FixValue(ctx, links)
        planner.GetInputPort("interaction").FixValue(ctx, k)
        planner.GetInputPort("push_history").FixValue(ctx, history)
        assert planner.GetOutputPort("command").Eval(ctx).action != "push_major"


def test_a_history_entry_that_is_not_an_outcome_is_an_error():
    with pytest.raises(ValueError, match=r"history\[0\]: expected a PushOutcome"):
        random_push(KinematicModel(bodies=(), joints=(), ok=False), _links(), 0, ("x",))


@pytest.mark.parametrize(
    "field, value",
    [
        ("still_weight", 0.0),
        ("segmented_still_weight", 1.5),
        ("repeat_radius", -1.0),
        ("repeat_min_cos", 2.0),
    ],
)
def test_bad_history_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        RandomPlannerConfig(**{field: value})


def test_once_something_moved_a_futile_push_makes_its_link_a_little_rarer():
    """The static body's link still holds the joints not found yet (a closed drawer): a
    futile push there weighs 0.5, not 0.2."""
    links = _links()
    history = (_futile(links[0]),)
    config = RandomPlannerConfig(seed=3)
    picks = [random_push(_model(), links, k, history, config=config) for k in range(300)]
    share = [c.link for c in picks].count(0) / len(picks)
    assert 0.13 < share < 0.28  # weights 0.5 : 1 : 1, so 0.2
    uniform = RandomPlannerConfig(seed=3, segmented_still_weight=1.0)
    picks = [random_push(_model(), links, k, history, config=uniform) for k in range(300)]
    assert 0.25 < [c.link for c in picks].count(0) / len(picks) < 0.42
    from systems.planners import repeats_futile_push

    assert not any(repeats_futile_push(c, history) for c in picks)


def test_before_anything_moved_objects_are_drawn_by_size():
    empty = KinematicModel(bodies=(), joints=(), ok=False)
    links = {0: _box((0.6, 0.0, 0.03), n=1600), 1: _box((0.8, 0.1, 0.03), n=100, seed=1)}
    picks = [random_push(empty, links, k).link for k in range(400)]
    # sqrt(1600) : sqrt(100) = 4 : 1.
    assert 0.72 < picks.count(0) / len(picks) < 0.88
    flat = RandomPlannerConfig(size_weighted=False)
    picks = [random_push(empty, links, k, config=flat).link for k in range(400)]
    assert 0.4 < picks.count(0) / len(picks) < 0.6
    # Once a body was seen moving, links are drawn uniformly whatever their size.
    picks = [random_push(_model(), links, k).link for k in range(400)]
    assert 0.4 < picks.count(0) / len(picks) < 0.6


def test_a_bad_history_on_the_port_is_reported_not_dropped():
    planner = RandomPlanner()
    ctx = planner.CreateDefaultContext()
    planner.GetInputPort("kinematic_model").FixValue(
        ctx, KinematicModel(bodies=(), joints=(), ok=False)
    )
    planner.GetInputPort("link_points_W").FixValue(ctx, _links())
    planner.GetInputPort("interaction").FixValue(ctx, 0)
    planner.GetInputPort("push_history").FixValue(ctx, ("not an outcome",))
    assert planner.GetOutputPort("command").Eval(ctx) is None
    assert "history[0]: expected a PushOutcome" in planner.last_message


def test_a_link_whose_every_primitive_was_refused_is_not_drawn_while_another_is_left():
    """Cupboard seed 1: the controller refused ten commands on an out-of-reach link in a
    row, and the run ended on refusals after six pushes."""
    from perception.evidence import PushOutcome
    from planning.push_primitives import push_primitives

    links = _links()
    refused = tuple(
        PushOutcome(command=c, moved=False, refused=True) for c in push_primitives(links[2], link=2)
    )
    config = RandomPlannerConfig(seed=7)
    for model in (_model(), KinematicModel(bodies=(), joints=(), ok=False)):
        picks = [random_push(model, links, k, refused, config=config) for k in range(60)]
        assert {c.link for c in picks} == {0, 1}
    # One primitive of link 2 refused: the link is still drawn, with the others.
    some = refused[:1]
    picks = [random_push(_model(), links, k, some, config=config) for k in range(60)]
    on_two = {c.action for c in picks if c.link == 2}
    assert on_two and refused[0].command.action not in on_two
    # Every primitive of every link refused: the planner still pushes (uniform).
    everything = refused + tuple(
        PushOutcome(command=c, moved=False, refused=True)
        for i in (0, 1)
        for c in push_primitives(links[i], link=i)
    )
    assert random_push(_model(), links, 0, everything, config=config) is not None


def test_a_refused_outcome_moved_nothing():
    from perception.evidence import PushOutcome

    c = PushCommand(contact_point_W=[0.6, 0.0, 0.02], direction_W=[1, 0, 0], distance=0.05)
    assert PushOutcome(command=c, moved=False, refused=True).refused
    assert not PushOutcome(command=c, moved=True).refused
    with pytest.raises(ValueError, match="refused command moved nothing"):
        PushOutcome(command=c, moved=True, refused=True)
