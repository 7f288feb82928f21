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
Each split minimizes, and is accepted by, one weighted and size-independent
form of the thesis's "a split may not remove more than half of the edges",
measured against the pieces rather than as a raw cut (so it never prefers to
peel off one vertex; pieces smaller than ``min_size`` are not candidates):

    ratio(A, B) = density(cut) / min(density(A), density(B)),

the mean weight of the separated pairs over the mean weight of the pairs inside
the sparser piece (densities are per pair, or per unit of an optional
``capacity``, see :func:`cluster_affinity`). The split is made only when
``ratio <= stop_fraction`` (1/2): both pieces hold together at least twice as
strongly as they hold to each other; otherwise the graph is highly connected
and becomes a cluster. A complete graph or a uniform random graph has ratio ~1
and is never split; two bodies whose cross pairs are on average less than half
as strong as their inner pairs are split, whatever their sizes. Comparing with
the sparser piece (not the denser) keeps a body whose evidence has internal
structure (a tight sub-group near a hinge) from being cut around that group;
the price is that a piece holding several bodies looks sparse, so the first
split of a scene whose bodies barely move relative to each other may be
refused (one body found where motion evidence is weak).

After the recursion the same rule is applied to every pair of final
clusters: while the cut between two clusters is more than half as strong as
the inside of the sparser of them, the pair merges (an early cut that mainly
separated other bodies may have cut one body in two on the way). Finally each
kept vertex moves to the cluster it is most strongly tied to, and a vertex
whose tie to its cluster is at most ``stop_fraction`` of the cluster's density
is dropped as an outlier.

Last, the same rule is applied to whole clusters (``drop_sparse_clusters``,
added by engineer K, beyond E's version): a cluster whose internal density is at
most ``stop_fraction`` of the densest cluster's is dropped (labels -1). Bad
features (jumping, drifting, swapped tracks) are weakly tied to every body and
to each other; as a group their graph is nearly uniform, so no split divides
them and, with 8 or more of them, they came out as an extra "body" (measured in
``benchmarks/segmentation.py``: on the synthetic scenes, 5 of 24 runs had such
a cluster, mostly bad features; the drop removes them without losing a body).

The split is found with the standard spectral relaxation
(the Fiedler vector of the normalized Laplacian, computed with LAPACK/ARPACK
through scipy), a sweep over all prefixes of the Fiedler order (vectorized,
O(n^2) for dense graphs), and greedy single-vertex moves while the ratio drops
(each move O(n)). A final polish moves each kept vertex to the cluster it is
most strongly tied to. Disconnected components are separated first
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
    "cluster_densities",
    "highly_connected_subgraphs",
    "split_ratio",
]

#: Which piece's density the split and merge tests compare the cut with.
_SPLIT_PIECE = "sparser"
_MERGE_PIECE = "sparser"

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
            mean weight of the pairs inside the sparser piece (see
            :func:`split_ratio`). Thesis: one half.
        refine_moves: at most this many greedy single-vertex moves refine each
            spectral split (0 disables refinement).
        num_eigenvectors: how many non-trivial eigenvectors of the normalized
            Laplacian each split sweeps (several bodies of similar strength make
            the second eigenvalue nearly degenerate).
        polish_passes: passes that move each kept vertex to the cluster with
            the largest mean weight to it, correcting early mistakes of the
            recursion (0 disables).
        max_depth: safety bound on the recursion depth.
        drop_sparse_clusters: drop every final cluster whose internal density
            is at most ``stop_fraction`` of the densest cluster's (a group of
            outliers, not a body; see the module docstring). False keeps them
            (E's first version).
    """

    min_size: int = 8
    stop_fraction: float = 0.5
    refine_moves: int = 50
    num_eigenvectors: int = 4
    polish_passes: int = 10
    max_depth: int = 64
    drop_sparse_clusters: bool = True

    def __post_init__(self):
        if int(self.min_size) < 1:
            raise ValueError(f"min_size: expected an integer >= 1, got {self.min_size}")
        if not 0.0 < float(self.stop_fraction) < 1.0:
            raise ValueError(f"stop_fraction: expected a value in (0, 1), got {self.stop_fraction}")
        if int(self.refine_moves) < 0:
            raise ValueError(f"refine_moves: expected >= 0, got {self.refine_moves}")
        if int(self.num_eigenvectors) < 1:
            raise ValueError(f"num_eigenvectors: expected >= 1, got {self.num_eigenvectors}")
        if int(self.polish_passes) < 0:
            raise ValueError(f"polish_passes: expected >= 0, got {self.polish_passes}")
        if int(self.max_depth) < 1:
            raise ValueError(f"max_depth: expected >= 1, got {self.max_depth}")


def split_ratio(
    W: np.ndarray,
    in_a: np.ndarray,
    capacity: np.ndarray | None = None,
    *,
    piece: str = "sparser",
) -> float:
    """How strongly a split cuts, relative to how strongly its pieces hold together.

    Args:
        W: (n, n) symmetric non-negative affinity (dense), zero diagonal.
        in_a: (n,) bool, True for the vertices of piece A.
        capacity: optional (n, n) symmetric non-negative baseline: the weight
            each pair would have if nothing spoke against it (None: 1 for
            every pair, i.e. densities are per pair).
        piece: "sparser" (the rule used here, for splits and merges) or
            "denser": which piece's density the cut is compared with.

    Returns:
        ``density(cut) / min(density(A), density(B))`` (``max`` for
        ``piece="denser"``) where a density is the sum of ``W`` over the pairs
        concerned divided by the sum of ``capacity`` over them: the mean weight
        of the pairs the split separates over the mean weight of the pairs
        inside the sparser (denser) piece.
        Each piece's density is shrunk towards the whole graph's by ``n``
        pseudo-pairs (small pieces are not trusted to be dense). 1.0 when a
        piece is empty or the graph has no weight; 0.0 when the cut has no
        capacity at all (the pieces are unrelated).
    """
    in_a = np.asarray(in_a, dtype=bool)
    C = np.ones_like(W) - np.eye(W.shape[0]) if capacity is None else capacity
    a = int(in_a.sum())
    b = in_a.size - a
    sums = []
    for M in (W, C):
        sums += [
            float(M[np.ix_(in_a, ~in_a)].sum()),
            0.5 * float(M[np.ix_(in_a, in_a)].sum()),
            0.5 * float(M[np.ix_(~in_a, ~in_a)].sum()),
        ]
    if piece not in ("denser", "sparser"):
        raise ValueError(f"piece: expected 'denser' or 'sparser', got {piece!r}")
    return float(_ratio(*sums, a, b, piece=piece))


def _ratio(cut_w, int_a_w, int_b_w, cut_c, int_a_c, int_b_c, a, b, piece="sparser"):
    """Vectorized :func:`split_ratio` from the cut and internal sums of W and capacity."""
    args = np.broadcast_arrays(
        *map(np.asarray, (cut_w, int_a_w, int_b_w, cut_c, int_a_c, int_b_c, a, b))
    )
    cut_w, int_a_w, int_b_w, cut_c, int_a_c, int_b_c, a, b = (x.astype(float) for x in args)
    n = a + b
    total_w = cut_w + int_a_w + int_b_w
    total_c = cut_c + int_a_c + int_b_c
    with np.errstate(invalid="ignore", divide="ignore"):
        dens_all = np.where(total_c > 0, total_w / np.where(total_c > 0, total_c, 1.0), 0.0)
        # n pseudo-pairs of average capacity at the graph's density.
        pseudo = n * total_c / np.maximum(n * (n - 1) / 2.0, 1.0)
        dens_a = (int_a_w + pseudo * dens_all) / np.maximum(int_a_c + pseudo, 1e-300)
        dens_b = (int_b_w + pseudo * dens_all) / np.maximum(int_b_c + pseudo, 1e-300)
        dens_cut = np.where(cut_c > 0, cut_w / np.where(cut_c > 0, cut_c, 1.0), 0.0)
        if piece == "denser":
            inner = np.maximum(dens_a, dens_b)
        else:
            inner = np.minimum(dens_a, dens_b)
        ratio = np.where(inner > 0, dens_cut / np.where(inner > 0, inner, 1.0), 1.0)
    return np.where((a > 0) & (b > 0), ratio, 1.0)


def _prefix_sums(M: np.ndarray, order: np.ndarray):
    """Cut and internal sums of every prefix split of ``order`` (sizes 1..n-1)."""
    Ms = M[np.ix_(order, order)]
    deg = Ms.sum(axis=1)
    total = 0.5 * deg.sum()
    vol = np.cumsum(deg)[:-1]
    internal_a = np.cumsum(np.tril(Ms, -1).sum(axis=1))[:-1]
    cut = vol - 2.0 * internal_a
    return cut, internal_a, total - internal_a - cut


def _sweep(
    W: np.ndarray, C: np.ndarray, order: np.ndarray, min_piece: int
) -> tuple[np.ndarray, float]:
    """Best prefix split of ``order`` by :func:`split_ratio`, vectorized."""
    n = order.size
    sizes = np.arange(1, n)
    ratio = _ratio(
        *_prefix_sums(W, order), *_prefix_sums(C, order), sizes, n - sizes, piece=_SPLIT_PIECE
    )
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
    W: np.ndarray, C: np.ndarray, in_a: np.ndarray, ratio: float, moves: int, min_piece: int
) -> tuple[np.ndarray, float]:
    """Greedy single-vertex moves, each the one that lowers the ratio most.

    The sums after moving each vertex are computed for all vertices at once
    from its weight to either side, so a move costs O(n).
    """
    in_a = in_a.copy()
    n = in_a.size
    floor = min(min_piece, n // 2)
    to_a = [M[:, in_a].sum(axis=1) for M in (W, C)]
    to_b = [M[:, ~in_a].sum(axis=1) for M in (W, C)]
    sums = []
    for k in range(2):
        int_a = 0.5 * to_a[k][in_a].sum()
        int_b = 0.5 * to_b[k][~in_a].sum()
        cut = to_b[k][in_a].sum()
        sums.append((cut, int_a, int_b))
    for _ in range(moves):
        a = int(in_a.sum())
        new = []
        for k in range(2):
            cut, int_a, int_b = sums[k]
            ta, tb = to_a[k], to_b[k]
            new.append(
                (
                    np.where(in_a, cut - tb + ta, cut - ta + tb),
                    np.where(in_a, int_a - ta, int_a + ta),
                    np.where(in_a, int_b + tb, int_b - tb),
                )
            )
        size_a = np.where(in_a, a - 1, a + 1)
        r = _ratio(*new[0], *new[1], size_a, n - size_a, piece=_SPLIT_PIECE)
        r = np.where(np.minimum(size_a, n - size_a) >= floor, r, np.inf)
        v = int(np.argmin(r))
        if not r[v] < ratio - 1e-12:
            break
        ratio = float(r[v])
        sums = [tuple(float(x[v]) for x in new[k]) for k in range(2)]
        sign = -1.0 if in_a[v] else 1.0  # v leaves A (or joins it)
        for k, M in enumerate((W, C)):
            to_a[k] = to_a[k] + sign * M[:, v]
            to_b[k] = to_b[k] - sign * M[:, v]
        in_a[v] = ~in_a[v]
    return in_a, ratio


def _top_eigenpairs(A: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest eigenpairs of the symmetric ``A``, robustly.

    LAPACK's subset drivers can return fewer vectors than asked, or fail to
    converge, on highly degenerate spectra (a complete graph, say); the full
    divide-and-conquer solver is the fallback, then numpy's.
    """
    n = A.shape[0]
    try:
        vals, vecs = scipy.linalg.eigh(A, subset_by_index=[n - k, n - 1], driver="evx")
        if vecs.shape[1] == k:
            return vals, vecs
    except np.linalg.LinAlgError:
        pass
    try:
        vals, vecs = scipy.linalg.eigh(A, driver="evd")
    except np.linalg.LinAlgError:
        vals, vecs = np.linalg.eigh(A)
    return vals[-k:], vecs[:, -k:]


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
        vals, vecs = _top_eigenpairs(A, count + 1)
    else:
        vals, vecs = scipy.sparse.linalg.eigsh(scipy.sparse.csr_array(A), k=count + 1, which="LA")
    vecs = vecs[:, np.argsort(-vals, kind="stable")]
    return [np.argsort(vecs[:, j] * d_inv_sqrt, kind="stable") for j in range(1, count + 1)]


def _best_split(
    W: np.ndarray, C: np.ndarray, moves: int, count: int, min_piece: int
) -> tuple[np.ndarray, float] | None:
    """The lowest-ratio split found for a connected graph, or None if none."""
    best = None
    for order in _spectral_orders(W, count):
        in_a, ratio = _sweep(W, C, order, min_piece)
        if best is None or ratio < best[1]:
            best = (in_a, ratio)
    if best is not None and moves:
        best = _refine(W, C, best[0], best[1], moves, min_piece)
    return best


def _check_affinity(W: Any, name: str = "W") -> np.ndarray:
    if scipy.sparse.issparse(W):
        W = W.toarray()
    try:
        W = np.array(W, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: cannot convert to a float array: {e}") from e
    if W.ndim != 2 or W.shape[0] != W.shape[1]:
        raise ValueError(f"{name}: expected a square (n, n) matrix, got shape {W.shape}")
    if not np.all(np.isfinite(W)):
        raise ValueError(
            f"{name}: expected finite weights (use 0 for no edge), got NaN or infinity"
        )
    if np.any(W < 0):
        raise ValueError(f"{name}: expected non-negative weights, got minimum {W.min()}")
    if W.size and np.abs(W - W.T).max() > 1e-9 * max(1.0, np.abs(W).max()):
        raise ValueError(f"{name}: expected a symmetric matrix")
    np.fill_diagonal(W, 0.0)
    return W


def cluster_affinity(
    W: Any, *, capacity: Any = None, config: ClusteringConfig | None = None
) -> np.ndarray:
    """Recursive min-cut clustering of a weighted graph given as a matrix.

    Args:
        W: (n, n) symmetric affinity matrix with non-negative finite weights
            (0 = no edge); dense array or scipy sparse. The diagonal is ignored.
        capacity: optional (n, n) symmetric non-negative baseline weights:
            what each pair would weigh if nothing spoke against it being in one
            cluster. Densities in the stopping rule are ``sum W / sum
            capacity`` (see :func:`split_ratio`). None: 1 for every pair. The
            segmentation passes its distance priors here, so that a large body,
            whose far-apart features are unconnected by design, is not split
            for that alone.
        config: clustering parameters (``ClusteringConfig()`` if None).

    Returns:
        (n,) int64 labels: 0..m-1 for the m clusters kept (largest first,
        ties by smallest vertex), -1 for vertices in dropped small clusters.

    Raises:
        ValueError: if ``W`` (or ``capacity``) is not square, symmetric, finite
            and non-negative, or their shapes differ.
    """
    config = ClusteringConfig() if config is None else config
    W = _check_affinity(W)
    n = W.shape[0]
    if capacity is None:
        C = np.ones((n, n))
        np.fill_diagonal(C, 0.0)
    else:
        C = _check_affinity(capacity, "capacity")
        if C.shape != W.shape:
            raise ValueError(f"capacity: expected shape {W.shape}, got {C.shape}")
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
        best = _best_split(
            sub,
            C[np.ix_(nodes, nodes)],
            int(config.refine_moves),
            int(config.num_eigenvectors),
            min_size,
        )
        if best is None or best[1] > config.stop_fraction:
            clusters.append(nodes)  # highly connected: a cluster
            continue
        in_a, _ = best
        stack.append((nodes[in_a], depth + 1))
        stack.append((nodes[~in_a], depth + 1))
    clusters = [c for c in clusters if c.size >= min_size]
    for i, c in enumerate(clusters):
        labels[c] = i
    labels = _merge(W, C, labels, float(config.stop_fraction))
    labels = _polish(W, C, labels, int(config.polish_passes), float(config.stop_fraction))
    if config.drop_sparse_clusters:
        labels = _drop_sparse(W, C, labels, float(config.stop_fraction))
    # Largest first, ties by smallest vertex.
    kept = [np.flatnonzero(labels == c) for c in range(len(clusters))]
    kept = [c for c in kept if c.size >= min_size]
    kept.sort(key=lambda c: (-c.size, int(c.min())))
    labels = np.full(n, -1, dtype=np.int64)
    for i, c in enumerate(kept):
        labels[c] = i
    return labels


def _merge(W: np.ndarray, C: np.ndarray, labels: np.ndarray, stop_fraction: float) -> np.ndarray:
    """Merges pairs of clusters that the stopping rule would not have split.

    A recursion can cut one body in two at an early split that mainly
    separates other bodies (the pieces then sit in different branches). Here
    the rule is applied to every pair of final clusters: while some pair's
    union would be refused as a split (its ratio exceeds ``stop_fraction``),
    the pair with the highest ratio is merged.
    """
    labels = labels.copy()
    while True:
        num = int(labels.max()) + 1 if np.any(labels >= 0) else 0
        if num < 2:
            return labels
        rows = np.flatnonzero(labels >= 0)
        H = np.zeros((labels.size, num))
        H[rows, labels[rows]] = 1.0
        Sw = H.T @ W @ H  # (num, num) weight between (and, diagonal, twice inside) clusters
        Sc = H.T @ C @ H
        size = H.sum(axis=0)
        i, j = np.triu_indices(num, 1)
        r = _ratio(
            Sw[i, j],
            Sw[i, i] / 2,
            Sw[j, j] / 2,
            Sc[i, j],
            Sc[i, i] / 2,
            Sc[j, j] / 2,
            size[i],
            size[j],
        )
        r = np.where(Sc[i, j] > 0, r, 0.0)  # unrelated clusters never merge
        k = int(np.argmax(r))
        if not r[k] > stop_fraction:
            return labels
        labels[labels == j[k]] = i[k]
        labels[labels > j[k]] -= 1


def _polish(
    W: np.ndarray, C: np.ndarray, labels: np.ndarray, passes: int, stop_fraction: float
) -> np.ndarray:
    """Moves kept vertices to the cluster they are most strongly tied to.

    A recursion commits each vertex at the first split; a vertex on the wrong
    side of an early cut can never come back. These passes reassign each kept
    vertex to the cluster with the largest mean weight to it (``sum W / sum
    capacity`` over the cluster's other members). Dropped vertices stay dropped.

    The stopping rule is then applied to single vertices, which the sweep does
    not offer as pieces: a vertex whose mean weight to its cluster is at most
    ``stop_fraction`` of the cluster's internal density would be split off, so
    it is dropped (an outlier: a feature that jumped, drifted or was swapped
    has weak ties to every body).
    """
    kept = labels >= 0
    num = int(labels.max()) + 1 if kept.any() else 0
    if num < 2:
        return labels
    rows = np.flatnonzero(kept)
    for _ in range(passes):
        onehot = np.zeros((labels.size, num))
        onehot[rows, labels[rows]] = 1.0
        sums = W[rows] @ onehot  # (kept, num) weight to each cluster
        caps = C[rows] @ onehot  # the diagonal of C is 0: the vertex itself is excluded
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(caps > 0, sums / np.where(caps > 0, caps, 1.0), -np.inf)
        best = np.argmax(mean, axis=1)
        if np.all(best == labels[rows]):
            break
        labels = labels.copy()
        labels[rows] = best
    if rows.size:
        onehot = np.zeros((labels.size, num))
        onehot[rows, labels[rows]] = 1.0
        sums = (W[rows] @ onehot)[np.arange(rows.size), labels[rows]]
        caps = (C[rows] @ onehot)[np.arange(rows.size), labels[rows]]
        inner_w = np.bincount(labels[rows], weights=sums, minlength=num)
        inner_c = np.bincount(labels[rows], weights=caps, minlength=num)
        with np.errstate(invalid="ignore", divide="ignore"):
            own = np.where(caps > 0, sums / np.where(caps > 0, caps, 1.0), 0.0)
            dens = np.where(inner_c > 0, inner_w / np.where(inner_c > 0, inner_c, 1.0), 0.0)
        outlier = own <= stop_fraction * dens[labels[rows]]
        labels = labels.copy()
        labels[rows[outlier]] = -1
    return labels


def cluster_densities(W: np.ndarray, C: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Internal density of each cluster: ``sum W / sum C`` over its pairs.

    Args:
        W: (n, n) symmetric affinity, zero diagonal.
        C: (n, n) symmetric capacity, zero diagonal.
        labels: (n,) int labels, -1 for dropped vertices.

    Returns:
        (m,) densities of clusters 0..m-1 (``m = labels.max() + 1``); 0 for a
        cluster without internal capacity.
    """
    labels = np.asarray(labels, dtype=np.int64)
    num = int(labels.max()) + 1 if np.any(labels >= 0) else 0
    rows = np.flatnonzero(labels >= 0)
    H = np.zeros((labels.size, num))
    H[rows, labels[rows]] = 1.0
    inner_w = np.einsum("ic,ij,jc->c", H, W, H)
    inner_c = np.einsum("ic,ij,jc->c", H, C, H)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(inner_c > 0, inner_w / np.where(inner_c > 0, inner_c, 1.0), 0.0)


def _drop_sparse(
    W: np.ndarray, C: np.ndarray, labels: np.ndarray, stop_fraction: float
) -> np.ndarray:
    """Drops clusters held together at most ``stop_fraction`` as strongly as the densest."""
    dens = cluster_densities(W, C, labels)
    if dens.size < 2 or not dens.max() > 0:
        return labels
    labels = labels.copy()
    for c in np.flatnonzero(dens <= stop_fraction * dens.max()):
        labels[labels == c] = -1
    return labels


def highly_connected_subgraphs(
    graph: nx.Graph,
    *,
    weight: str | None = None,
    min_size: int = 8,
    stop_fraction: float = 0.5,
    refine_moves: int = 50,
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
            the sparser piece's internal density (thesis: 1/2).
        refine_moves: greedy single-vertex moves refining each spectral split.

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
        refine_moves=refine_moves,
    )
    nodes = list(graph.nodes)
    if not nodes:
        return []
    W = nx.to_scipy_sparse_array(graph, nodelist=nodes, weight=weight, format="csr")
    labels = cluster_affinity(W, config=config)
    return [{nodes[i] for i in np.flatnonzero(labels == c)} for c in range(int(labels.max()) + 1)]
