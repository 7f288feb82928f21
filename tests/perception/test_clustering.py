"""Tests of the recursive min-cut clustering into highly connected subgraphs."""

import networkx as nx
import numpy as np
import pytest

from perception.clustering import (
    ClusteringConfig,
    cluster_affinity,
    highly_connected_subgraphs,
    split_ratio,
)


def _planted(rng, sizes, p_in, q_out, *, weighted):
    """A planted-partition graph: density p_in inside a block, q_out across."""
    n = sum(sizes)
    truth = np.repeat(np.arange(len(sizes)), sizes)
    same = truth[:, None] == truth[None, :]
    edges = rng.random((n, n)) < np.where(same, p_in, q_out)
    edges = np.triu(edges, 1)
    edges = edges | edges.T
    if not weighted:
        return edges.astype(float), truth
    w = np.where(same, rng.uniform(0.5, 1.0, (n, n)), rng.uniform(0.0, 0.5, (n, n)))
    w = np.triu(w, 1)
    return edges * (w + w.T), truth


def _same_partition(labels, truth):
    """True iff labels equal truth up to a renaming of clusters."""
    pairs = set(zip(labels.tolist(), truth.tolist(), strict=True))
    return len(pairs) == len(set(truth.tolist())) == len(set(labels.tolist()))


@pytest.mark.parametrize(
    ("sizes", "p_in", "q_out", "weighted"),
    [
        ([100, 100, 100], 1.0, 0.5, True),  # dense: every pair has an edge inside a body
        ([150, 100, 50], 0.6, 0.1, False),  # unequal bodies, unweighted, noise edges
        ([60, 60, 60, 60, 60], 0.9, 0.2, True),  # five bodies
        ([40, 40], 0.5, 0.05, False),
        ([30] * 8, 0.8, 0.1, False),  # eight small bodies: needs the final polish
    ],
)
def test_planted_partitions_are_recovered(sizes, p_in, q_out, weighted):
    rng = np.random.default_rng(7)
    W, truth = _planted(rng, sizes, p_in, q_out, weighted=weighted)
    labels = cluster_affinity(W, config=ClusteringConfig(min_size=8))
    assert np.all(labels >= 0)
    assert _same_partition(labels, truth)
    # Largest first.
    counts = np.bincount(labels)
    assert np.all(np.diff(counts) <= 0)


def test_dense_weighted_graph_is_not_peeled_one_vertex_at_a_time():
    # The case of MEASURED.md: a dense 300-node weighted graph, where the global
    # min cut splits off a single vertex. Every pair is connected; cross-body
    # weights are noisy and overlap the within-body ones.
    rng = np.random.default_rng(3)
    truth = np.repeat([0, 1, 2], 100)
    same = truth[:, None] == truth[None, :]
    w = np.where(same, rng.uniform(0.3, 1.0, (300, 300)), rng.uniform(0.0, 0.4, (300, 300)))
    w = np.triu(w, 1)
    W = w + w.T
    labels = cluster_affinity(W)
    assert _same_partition(labels, truth)
    # ... while the global minimum cut really does split off one vertex.
    graph = nx.from_numpy_array(W[:60, :60])
    cut_value, (side_a, side_b) = nx.stoer_wagner(graph)
    assert min(len(side_a), len(side_b)) == 1


def test_complete_and_random_graphs_stay_whole():
    rng = np.random.default_rng(1)
    complete = np.ones((50, 50)) - np.eye(50)
    assert np.all(cluster_affinity(complete) == 0)
    er, _ = _planted(rng, [120], 0.3, 0.0, weighted=False)
    labels = cluster_affinity(er)
    assert np.all(labels == 0)


def test_split_ratio_matches_hand_computation():
    # Two triangles joined by one edge: 7 edges in 15 pairs overall. Piece
    # densities are shrunk towards 7/15 by n = 6 pseudo-pairs.
    graph = nx.Graph([(0, 1), (1, 2), (0, 2), (3, 4), (4, 5), (3, 5), (2, 3)])
    W = nx.to_numpy_array(graph, nodelist=range(6))
    prior = 6 * 7 / 15
    in_a = np.array([True, True, True, False, False, False])
    dens_piece = (3 + prior) / (3 + 6)
    assert split_ratio(W, in_a) == pytest.approx((1 / 9) / dens_piece)
    # Vertex 0 alone: 2 of its 5 pairs are edges; the rest {1..5} has 5 edges
    # in 10 pairs; a lone vertex has no pairs, so its density is the prior's.
    single = np.zeros(6, dtype=bool)
    single[0] = True
    dens_rest = (5 + prior) / (10 + 6)
    assert split_ratio(W, single) == pytest.approx((2 / 5) / min(dens_rest, 7 / 15))
    assert split_ratio(W, single, piece="denser") == pytest.approx((2 / 5) / dens_rest)
    # An empty piece is no split.
    assert split_ratio(W, np.zeros(6, dtype=bool)) == 1.0


def test_stop_rule_refuses_splits_that_remove_more_than_half():
    # Two 10-cliques joined completely: cutting them apart would remove pairs
    # as strong as those inside: they form one subgraph.
    n = 20
    W = np.ones((n, n)) - np.eye(n)
    labels = cluster_affinity(W, config=ClusteringConfig(min_size=4))
    assert np.all(labels == 0)
    # Thin the cross edges to a density of ~1/4 (< 1/2 of the inside): now the
    # split is allowed.
    rng = np.random.default_rng(0)
    cross = np.zeros((n, n), dtype=bool)
    cross[:10, 10:] = rng.random((10, 10)) < 0.25
    cross = cross | cross.T
    W2 = W.copy()
    W2[:10, 10:] = 0
    W2[10:, :10] = 0
    W2[cross] = 1
    labels = cluster_affinity(W2, config=ClusteringConfig(min_size=4))
    assert _same_partition(labels, np.repeat([0, 1], 10))


def test_small_components_are_dropped_and_components_split():
    graph = nx.Graph()
    graph.add_edges_from(nx.complete_graph(["a", "b", "c"]).edges)  # 3 nodes: dropped (planar)
    graph.add_edges_from(nx.complete_graph(["p", "q", "r", "s"]).edges)  # kept
    graph.add_edges_from(nx.complete_graph(range(10, 20)).edges)  # kept
    graph.add_node("lonely")
    clusters = highly_connected_subgraphs(graph, min_size=4)
    assert clusters == [set(range(10, 20)), {"p", "q", "r", "s"}]
    # The 3-D rule (< 8 dropped) keeps only the 10-clique.
    assert highly_connected_subgraphs(graph, min_size=8) == [set(range(10, 20))]


def test_weighted_networkx_graph_uses_the_weight_attribute():
    rng = np.random.default_rng(5)
    W, truth = _planted(rng, [30, 30], 1.0, 1.0, weighted=True)
    # Every pair is an edge; only the weights tell the bodies apart.
    graph = nx.from_numpy_array(W)
    weighted = highly_connected_subgraphs(graph, weight="weight")
    assert sorted(map(sorted, weighted)) == [list(range(30)), list(range(30, 60))]
    unweighted = highly_connected_subgraphs(graph, weight=None)
    assert unweighted == [set(range(60))]


@pytest.mark.parametrize(
    ("W", "match"),
    [
        (np.ones((3, 4)), "square"),
        (np.array([[0.0, -1.0], [-1.0, 0.0]]), "non-negative"),
        (np.array([[0.0, np.nan], [np.nan, 0.0]]), "finite"),
        (np.array([[0.0, 1.0], [0.0, 0.0]]), "symmetric"),
    ],
)
def test_bad_affinity_is_refused(W, match):
    with pytest.raises(ValueError, match=match):
        cluster_affinity(W)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="stop_fraction"):
        ClusteringConfig(stop_fraction=1.5)
    with pytest.raises(ValueError, match="min_size"):
        ClusteringConfig(min_size=0)
    with pytest.raises(ValueError, match="graph"):
        highly_connected_subgraphs(nx.DiGraph([(0, 1)]))
    assert highly_connected_subgraphs(nx.Graph()) == []


def test_complete_graph_spectrum_is_handled():
    # A complete graph has a (n-1)-fold degenerate spectrum; LAPACK's MRRR subset
    # driver returned a single eigenvector for it and the split search crashed.
    from perception.clustering import _spectral_orders

    W = np.ones((45, 45)) - np.eye(45)
    orders = _spectral_orders(W, 4)
    assert len(orders) == 4
    assert all(sorted(o) == list(range(45)) for o in orders)


def test_a_weakly_tied_group_of_outliers_is_dropped_not_a_body():
    # Two bodies of 60 (inner weights ~0.8, cross ~0.1) and 20 outliers tied
    # weakly to each other (~0.35) and barely to the bodies (~0.1): the
    # outliers' graph is uniform, so no split divides them, and each outlier is
    # as strongly tied to the others as they are among themselves (the
    # single-vertex rule keeps them).
    rng = np.random.default_rng(4)
    truth = np.repeat([0, 1, 2], [60, 60, 20])
    same = truth[:, None] == truth[None, :]
    W = np.where(same, rng.uniform(0.7, 0.9, same.shape), rng.uniform(0.05, 0.15, same.shape))
    outlier = truth == 2
    W = np.where(outlier[:, None] & outlier[None, :], rng.uniform(0.3, 0.4, same.shape), W)
    W = np.triu(W, 1)
    W = W + W.T
    kept = cluster_affinity(W, config=ClusteringConfig(min_size=8, drop_sparse_clusters=False))
    assert int(kept.max()) + 1 == 3  # the outliers come out as a "body"
    assert np.all(kept[outlier] == kept[outlier][0]) and kept[outlier][0] >= 0
    labels = cluster_affinity(W, config=ClusteringConfig(min_size=8))
    assert np.all(labels[outlier] == -1)
    assert _same_partition(labels[~outlier], truth[~outlier])
