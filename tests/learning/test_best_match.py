"""best_match's pruned search gives the answer of trying every stored state in order."""

import networkx as nx
import numpy as np

from learning.matching import best_match, match_graphs
from learning.qfunction import InstanceQFunction
from learning.relational_state import RelationalState


def _reference_best_match(current, stored_graphs, property_names):
    """Every stored graph in index order; the first exact match with all properties wins."""
    best = None
    for i, g in enumerate(stored_graphs):
        m = match_graphs(current, g, property_names)
        if m is not None and (best is None or m.rank() < best[1].rank()):
            best = (i, m)
            if m.exact and m.dropped == 0:
                break
    return best


def _random_state_graph(rng, n):
    g = nx.Graph()
    for i in range(n):
        g.add_node(i, props=(("size", "s" if rng.random() < 0.8 else "l"),))
    for i in range(1, n):
        if rng.random() < 0.9:
            j = int(rng.integers(i)) if rng.random() < 0.3 else i - 1
            g.add_edge(i, j, joint=str(rng.choice(["R", "P", "D"])), order=int(rng.integers(8)))
    return g


def test_pruned_search_equals_trying_every_stored_state():
    rng = np.random.default_rng(0)
    stored = [_random_state_graph(rng, int(rng.integers(1, 7))) for _ in range(40)]
    currents = [_random_state_graph(rng, int(rng.integers(1, 7))) for _ in range(12)]
    # Relabelled copies of stored states: exact matches, some of them twice in the table.
    stored += [stored[3], stored[17]]
    for k in (3, 17, 25, 40):
        g = stored[k]
        perm = rng.permutation(g.number_of_nodes())
        currents.append(nx.relabel_nodes(g, {i: int(p) for i, p in enumerate(perm)}))
    exact = 0
    for current in currents:
        want = _reference_best_match(current, stored, ("size",))
        got = best_match(current, stored, ("size",))
        assert (got is None) == (want is None)
        assert got[0] == want[0] and got[1] == want[1]
        exact += got[1].exact and got[1].dropped == 0
    assert exact >= 4


def test_lookup_cache_follows_new_experience():
    q = InstanceQFunction()
    one = RelationalState.from_edges({0: {"size": "s"}, 1: {"size": "s"}}, [(0, 1, "R")])
    two = RelationalState.from_edges(
        {0: {"size": "s"}, 1: {"size": "s"}, 2: {"size": "l"}}, [(0, 1, "R"), (1, 2, "P")]
    )
    q.update(one, 1, "push_major", 2.0)
    assert not q._lookup(two)[1].exact  # only a partial match so far
    q.update(two, 2, "pull_minor", 1.0)  # a new stored state: the cached lookup is stale
    found = q._lookup(two)
    assert found[0] == 1 and found[1].exact
    assert q.values(two)[(2, "pull_minor")].q == 1.0
