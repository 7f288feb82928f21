"""Recursive min-cut clustering into highly connected subgraphs (thesis 6.2.2, 7.4).

The thesis finds rigid bodies as the *highly connected subgraphs* of a feature
graph (Hartuv & Shamir's HCS algorithm): it cuts the graph in two with a minimum
cut, recurses on both halves, and stops when splitting a graph "requires
removing more than half of its edges". Components that are too small are
dropped (planar: <= 3 features; 3-D: < 8 features).

Why not the plain global minimum cut
------------------------------------
On the dense, noisy graphs perception produces, the global minimum cut (e.g.
``networkx.stoer_wagner``) nearly always splits off a single weakly connected
vertex: its cut is the vertex's degree, far below the cut between two bodies of
a hundred features each (MEASURED.md: 1 vs 299 on a dense 300-node graph, in 5 s).
A recursion on such cuts peels vertices one at a time and never finds bodies.

What this module does instead
-----------------------------
Each split is chosen by *conductance* (the normalized minimum cut,
``cut / min(vol(A), vol(B))``), which measures the cut against the edges of the
pieces and so never prefers to peel off one vertex. The thesis's stopping rule
is then applied as a weighted, size-independent form of "a split may not remove
more than half of the edges":

    ratio(A, B) = density(cut) / max(density(A), density(B)),

the mean weight of the separated pairs over the mean weight of the pairs inside
the denser piece. The split is made only when ``ratio <= stop_fraction`` (1/2);
otherwise the graph is highly connected and becomes a cluster. A complete graph
or a uniform random graph has ratio ~1 and is never split; two bodies whose
cross pairs are on average less than half as strong as their inner pairs are
split, whatever the number of bodies or their sizes (a rule on raw edge counts,
``cut > |E(A)|/2``, gets stricter with every extra body in the graph).

The split is found with the standard spectral relaxation
(the Fiedler vector of the normalized Laplacian, computed with LAPACK/ARPACK
through scipy), a sweep over all prefixes of the Fiedler order (vectorized,
O(n^2) for dense graphs), and a few greedy refinement passes that move single
vertices while the ratio drops. Disconnected components are separated first
(a cut of zero).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph
import scipy.sparse.linalg

__all__ = [
    "ClusteringConfig",
    "cluster_affinity",
    "highly_connected_subgraphs",
    "split_ratio",
]

#: Graphs with at most this many vertices use a dense eigensolver.
_DENSE_LIMIT = 2500


@dataclass(frozen=True, kw_only=True)
class ClusteringConfig:
    """Parameters of the recursive min-cut clustering.

    Fields:
        min_size: clusters with fewer vertices are dropped (label -1). The
            thesis drops planar components with <= 3 features (``min_size=4``)
            and 3-D clusters with < 8 features (``min_size=8``).
        stop_fraction: a split is refused (the graph is highly connected) when
            the mean weight of the pairs it separates exceeds this share of the
            mean weight of the pairs inside the denser piece (see
            :func:`split_ratio`). Thesis: one half.
        refine_passes: greedy single-vertex refinement passes after each
            spectral split (0 disables refinement).
        num_eigenvectors: how many non-trivial eigenvectors of the normalized
            Laplacian each split sweeps (several bodies of similar strength make
            the second eigenvalue nearly degenerate).
        polish_passes: passes that move each kept vertex to the cluster with
            the largest mean weight to it, correcting early mistakes of the
            recursion (0 disables).
        max_depth: safety bound on the recursion depth.
    """

    min_size: int = 8
    stop_fraction: float = 0.5
    refine_passes: int = 10
    num_eigenvectors: int = 4
    polish_passes: int = 3
    max_depth: int = 64

    def __post_init__(self):
        if int(self.min_size) < 1:
            raise ValueError(f"min_size: expected an integer >= 1, got {self.min_size}")
        if not 0.0 < float(self.stop_fraction) < 1.0:
            raise ValueError(f"stop_fraction: expected a value in (0, 1), got {self.stop_fraction}")
        if int(self.refine_passes) < 0:
            raise ValueError(f"refine_passes: expected >= 0, got {self.refine_passes}")
        if int(self.num_eigenvectors) < 1:
            raise ValueError(f"num_eigenvectors: expected >= 1, got {self.num_eigenvectors}")
        if int(self.polish_passes) < 0:
            raise ValueError(f"polish_passes: expected >= 0, got {self.polish_passes}")
        if int(self.max_depth) < 1:
            raise ValueError(f"max_depth: expected >= 1, got {self.max_depth}")


def split_ratio(W: np.ndarray, in_a: np.ndarray) -> float:
    """How strongly a split cuts, relative to how strongly its pieces hold together.

    Args:
        W: (n, n) symmetric non-negative affinity (dense), zero diagonal.
        in_a: (n,) bool, True for the vertices of piece A.

    Returns:
        ``density(cut) / max(density(A), density(B))``: the mean weight of the
        pairs the split separates over the mean weight of the pairs inside the
        denser piece, each piece's density shrunk towards the whole graph's by
        ``n`` pseudo-pairs (small pieces are not trusted to be dense). 1.0 when
        a piece is empty or the graph has no weight.
    """
    in_a = np.asarray(in_a, dtype=bool)
    a = int(in_a.sum())
    b = in_a.size - a
    cut = float(W[np.ix_(in_a, ~in_a)].sum())
    int_a = 0.5 * float(W[np.ix_(in_a, in_a)].sum())
    int_b = 0.5 * float(W[np.ix_(~in_a, ~in_a)].sum())
    return float(_ratio(cut, int_a, int_b, a, b))


def _ratio(cut, int_a, int_b, a, b):
    """Vectorized :func:`split_ratio` from cut and internal weights and piece sizes.

    A piece's density is shrunk towards the whole graph's density by ``n``
    pseudo-pairs, so that a small piece that is dense by chance (the sweep
    looks for exactly those) does not pass for a body.
    """
    cut, int_a, int_b, a, b = np.broadcast_arrays(*map(np.asarray, (cut, int_a, int_b, a, b)))
    n = a + b
    pairs_a = a * (a - 1) / 2.0
    pairs_b = b * (b - 1) / 2.0
    total = cut + int_a + int_b
    dens_all = total / np.maximum(n * (n - 1) / 2.0, 1)
    dens_a = (int_a + n * dens_all) / (pairs_a + n)
    dens_b = (int_b + n * dens_all) / (pairs_b + n)
    dens_cut = cut / np.maximum(a * b, 1)
    inner = np.maximum(dens_a, dens_b)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(inner > 0, dens_cut / np.where(inner > 0, inner, 1.0), 1.0)
    return np.where((a > 0) & (b > 0), ratio, 1.0)


def _sweep(W: np.ndarray, order: np.ndarray, min_piece: int) -> tuple[np.ndarray, float]:
    """Best prefix split of ``order`` by :func:`split_ratio`, vectorized."""
    n = order.size
    Ws = W[np.ix_(order, order)]
    deg = Ws.sum(axis=1)
    total = 0.5 * deg.sum()
    vol = np.cumsum(deg)[:-1]  # volume of prefixes of size 1..n-1
    internal_a = np.cumsum(np.tril(Ws, -1).sum(axis=1))[:-1]
    cut = vol - 2.0 * internal_a
    internal_b = total - internal_a - cut
    sizes = np.arange(1, n)
    ratio = _ratio(cut, internal_a, internal_b, sizes, n - sizes)
    # Pieces smaller than a cluster would only be dropped: peeling them off one
    # at a time is what makes plain min-cut recursions fail, so they are not
    # candidates (unless the whole graph is too small for two clusters).
    big = np.minimum(sizes, n - sizes) >= min(min_piece, n // 2)
    ratio = np.where(big, ratio, np.inf)
    k = int(np.argmin(ratio))
    in_a = np.zeros(n, dtype=bool)
    in_a[order[: k + 1]] = True
    return in_a, float(ratio[k])


def _refine(
    W: np.ndarray, in_a: np.ndarray, ratio: float, passes: int, min_piece: int
) -> tuple[np.ndarray, float]:
    """Greedy passes moving the vertex with the best gain while the ratio drops."""
    for _ in range(passes):
        to_a = W[:, in_a].sum(axis=1)
        to_b = W[:, ~in_a].sum(axis=1)
        # Gain in cut weight if the vertex switches sides.
        gain = np.where(in_a, to_a - to_b, to_b - to_a)
        improved = False
        for v in np.argsort(gain)[:8]:  # a few most-misplaced candidates
            if gain[v] >= 0:
                break
            trial = in_a.copy()
            trial[v] = ~trial[v]
            if min(trial.sum(), (~trial).sum()) < min(min_piece, trial.size // 2):
                continue
            r = split_ratio(W, trial)
            if r < ratio - 1e-12:
                in_a, ratio, improved = trial, r, True
                break
        if not improved:
            break
    return in_a, ratio


def _spectral_orders(W: np.ndarray, count: int) -> list[np.ndarray]:
    """Vertex orders by the first non-trivial eigenvectors of the normalized Laplacian.

    With several bodies of similar strength the second eigenvalue is (nearly)
    degenerate and the Fiedler vector alone is an arbitrary mix of the body
    indicators, so the ``count`` next eigenvectors are all offered to the sweep.
    """
    n = W.shape[0]
    deg = W.sum(axis=1)
    if np.any(deg <= 0) or n < 2:
        return []
    count = max(1, min(count, n - 1))
    d_inv_sqrt = 1.0 / np.sqrt(deg)
    A = W * d_inv_sqrt[:, None] * d_inv_sqrt[None, :]
    if n <= _DENSE_LIMIT:
        # The largest eigenvalues of D^-1/2 W D^-1/2 (= smallest of the
        # normalized Laplacian); the very largest is the trivial one.
        vals, vecs = scipy.linalg.eigh(A, subset_by_index=[n - 1 - count, n - 1])
    else:
        vals, vecs = scipy.sparse.linalg.eigsh(scipy.sparse.csr_array(A), k=count + 1, which="LA")
    vecs = vecs[:, np.argsort(-vals, kind="stable")]
    return [np.argsort(vecs[:, j] * d_inv_sqrt, kind="stable") for j in range(1, count + 1)]


def _best_split(
    W: np.ndarray, passes: int, count: int, min_piece: int
) -> tuple[np.ndarray, float] | None:
    """The lowest-ratio split found for a connected graph, or None if none."""
    best = None
    for order in _spectral_orders(W, count):
        in_a, ratio = _sweep(W, order, min_piece)
        if best is None or ratio < best[1]:
            best = (in_a, ratio)
    if best is not None and passes:
        best = _refine(W, best[0], best[1], passes, min_piece)
    return best


def _check_affinity(W: Any) -> np.ndarray:
    if scipy.sparse.issparse(W):
        W = W.toarray()
    try:
        W = np.array(W, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"W: cannot convert to a float array: {e}") from e
    if W.ndim != 2 or W.shape[0] != W.shape[1]:
        raise ValueError(f"W: expected a square (n, n) matrix, got shape {W.shape}")
    if not np.all(np.isfinite(W)):
        raise ValueError("W: expected finite weights (use 0 for no edge), got NaN or infinity")
    if np.any(W < 0):
        raise ValueError(f"W: expected non-negative weights, got minimum {W.min()}")
    if W.size and np.abs(W - W.T).max() > 1e-9 * max(1.0, np.abs(W).max()):
        raise ValueError("W: expected a symmetric matrix")
    np.fill_diagonal(W, 0.0)
    return W


def cluster_affinity(W: Any, *, config: ClusteringConfig | None = None) -> np.ndarray:
    """Recursive min-cut clustering of a weighted graph given as a matrix.

    Args:
        W: (n, n) symmetric affinity matrix with non-negative finite weights
            (0 = no edge); dense array or scipy sparse. The diagonal is ignored.
        config: clustering parameters (``ClusteringConfig()`` if None).

    Returns:
        (n,) int64 labels: 0..m-1 for the m clusters kept (largest first,
        ties by smallest vertex), -1 for vertices in dropped small clusters.

    Raises:
        ValueError: if ``W`` is not square, symmetric, finite and non-negative.
    """
    config = ClusteringConfig() if config is None else config
    W = _check_affinity(W)
    n = W.shape[0]
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    clusters: list[np.ndarray] = []
    min_size = int(config.min_size)
    # Work stack of (vertex indices, depth).
    stack: list[tuple[np.ndarray, int]] = [(np.arange(n), 0)]
    while stack:
        nodes, depth = stack.pop()
        if nodes.size < min_size:
            continue  # too small to be a body, and splitting only makes it smaller
        sub = W[np.ix_(nodes, nodes)]
        num_comp, comp = scipy.sparse.csgraph.connected_components(
            scipy.sparse.csr_array(sub), directed=False
        )
        if num_comp > 1:
            for c in range(num_comp):
                stack.append((nodes[comp == c], depth))
            continue
        if nodes.size == 1 or depth >= config.max_depth:
            clusters.append(nodes)
            continue
        best = _best_split(sub, int(config.refine_passes), int(config.num_eigenvectors), min_size)
        if best is None or best[1] > config.stop_fraction:
            clusters.append(nodes)  # highly connected: a cluster
            continue
        in_a, _ = best
        stack.append((nodes[in_a], depth + 1))
        stack.append((nodes[~in_a], depth + 1))
    clusters = [c for c in clusters if c.size >= min_size]
    for i, c in enumerate(clusters):
        labels[c] = i
    labels = _polish(W, labels, int(config.polish_passes))
    # Largest first, ties by smallest vertex.
    kept = [np.flatnonzero(labels == c) for c in range(len(clusters))]
    kept = [c for c in kept if c.size >= min_size]
    kept.sort(key=lambda c: (-c.size, int(c.min())))
    labels = np.full(n, -1, dtype=np.int64)
    for i, c in enumerate(kept):
        labels[c] = i
    return labels


def _polish(W: np.ndarray, labels: np.ndarray, passes: int) -> np.ndarray:
    """Moves kept vertices to the cluster they are most strongly tied to.

    A recursion commits each vertex at the first split; a vertex on the wrong
    side of an early cut can never come back. These passes reassign each kept
    vertex to the cluster with the largest mean weight to it (its own cluster's
    mean excludes itself). Dropped vertices stay dropped.
    """
    kept = labels >= 0
    num = int(labels.max()) + 1 if kept.any() else 0
    if num < 2:
        return labels
    rows = np.flatnonzero(kept)
    for _ in range(passes):
        onehot = np.zeros((labels.size, num))
        onehot[rows, labels[rows]] = 1.0
        sizes = onehot.sum(axis=0)
        sums = W[rows] @ onehot  # (kept, num) weight to each cluster
        counts = np.broadcast_to(sizes, sums.shape).copy()
        counts[np.arange(rows.size), labels[rows]] -= 1.0  # exclude the vertex itself
        mean = np.where(counts > 0, sums / np.maximum(counts, 1.0), -np.inf)
        best = np.argmax(mean, axis=1)
        if np.all(best == labels[rows]):
            break
        labels = labels.copy()
        labels[rows] = best
    return labels


def highly_connected_subgraphs(
    graph: nx.Graph,
    *,
    weight: str | None = None,
    min_size: int = 8,
    stop_fraction: float = 0.5,
    refine_passes: int = 10,
) -> list[set]:
    """Splits a networkx graph into highly connected subgraphs by recursive min-cut.

    See the module docstring for the splitting and stopping rules.

    Args:
        graph: an undirected ``networkx.Graph`` (self loops are ignored).
        weight: the edge attribute holding non-negative weights, or None for an
            unweighted graph (every edge weighs 1). Edges without the attribute
            weigh 1.
        min_size: clusters with fewer nodes are dropped (planar thesis rule:
            ``min_size=4`` drops <= 3 features; 3-D rule: ``min_size=8``).
        stop_fraction: refuse a split whose cut density exceeds this share of
            the denser piece's internal density (thesis: 1/2).
        refine_passes: greedy refinement passes after each spectral split.

    Returns:
        The clusters as sets of nodes, largest first.

    Raises:
        ValueError: if ``graph`` is not an undirected networkx graph, or a
            weight is negative or not finite, or a parameter is out of range.
    """
    if not isinstance(graph, nx.Graph) or graph.is_directed():
        raise ValueError(
            f"graph: expected an undirected networkx.Graph, got {type(graph).__name__}"
        )
    if graph.is_multigraph():
        raise ValueError("graph: multigraphs are not supported; merge parallel edges first")
    config = ClusteringConfig(
        min_size=min_size,
        stop_fraction=stop_fraction,
        refine_passes=refine_passes,
    )
    nodes = list(graph.nodes)
    if not nodes:
        return []
    W = nx.to_scipy_sparse_array(graph, nodelist=nodes, weight=weight, format="csr")
    labels = cluster_affinity(W, config=config)
    return [{nodes[i] for i in np.flatnonzero(labels == c)} for c in range(int(labels.max()) + 1)]
