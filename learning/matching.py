"""Unification of relational states by graph matching (thesis section 11.3.3).

Retrieval first tries an exact match: a graph isomorphism that preserves the
joint labels and every link property. Failing that it ignores link properties,
the least discriminative first, and tries again. Failing that it looks for a
partial match: a subgraph monomorphism of the smaller structure into the larger
one (the current state may be a stored one before a joint was discovered, or
after). networkx's VF2 (Cordella et al.) does the matching; the graphs are the
size of real objects (a handful of links), so the NP-hardness does not bite.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
from networkx.algorithms import isomorphism

__all__ = ["Match", "best_match", "match_graphs"]


@dataclass(frozen=True)
class Match:
    """A unification of a stored state's graph with the current one.

    Attributes:
        mapping: stored vertex -> current vertex, for every matched vertex.
        exact: True for an isomorphism (a bijection), False for a monomorphism.
        dropped: how many link properties had to be ignored (0 = all matched).
        matched_edges: how many labelled edges the match preserves.
    """

    mapping: dict[int, int]
    exact: bool
    dropped: int
    matched_edges: int
    agreement: tuple[int, int] = (0, 0)

    def rank(self) -> tuple:
        """Sort key: smaller is a closer relation."""
        return (
            not self.exact,
            self.dropped,
            -self.matched_edges,
            -len(self.mapping),
            -self.agreement[0],
            -self.agreement[1],
        )


def _node_match(keep: tuple[str, ...]):
    def match(a: dict, b: dict) -> bool:
        pa, pb = dict(a["props"]), dict(b["props"])
        return all(pa.get(k) == pb.get(k) for k in keep)

    return match


def _edge_match(a: dict, b: dict) -> bool:
    """Same joint label and, where both edges carry one, the same configuration."""
    if a["joint"] != b["joint"]:
        return False
    return "config" not in a or "config" not in b or a["config"] == b["config"]


#: At most this many equivalent mappings are compared when choosing among symmetries.
MAX_MAPPINGS = 200


def _agreement(
    current: nx.Graph,
    stored: nx.Graph,
    mapping: dict[int, int],
    ranks: tuple[dict, dict] | None = None,
) -> tuple[int, int]:
    """(link properties equal, edges with the same discovery rank) under ``mapping``.

    Breaks ties between the symmetric mappings of one structure: a serial chain
    maps onto itself both ways, and the binding that keeps the most properties
    and the order of discovery is the one the thesis's worked example makes.
    ``ranks``: the edges' discovery ranks of (stored, current), from
    :func:`_edge_ranks` (computed here when not given).
    """
    props = sum(
        len(set(stored.nodes[s]["props"]) & set(current.nodes[c]["props"]))
        for s, c in mapping.items()
    )
    stored_rank, current_rank = ranks if ranks is not None else _edge_ranks(stored, current)
    orders = 0
    for (a, b), r in stored_rank.items():
        if a in mapping and b in mapping:
            e = tuple(sorted((mapping[a], mapping[b])))
            orders += current_rank.get(e) == r
    return props, orders


def _edge_ranks(stored: nx.Graph, current: nx.Graph) -> tuple[dict, dict]:
    """Edge (sorted ends) -> discovery rank, of ``stored`` and of ``current``."""
    return (
        {e: r for r, e in enumerate(_edges_by_order(stored))},
        {e: r for r, e in enumerate(_edges_by_order(current))},
    )


def _edges_by_order(g: nx.Graph) -> list[tuple[int, int]]:
    edges = sorted(g.edges(data=True), key=lambda e: (e[2].get("order", 0), min(e[:2])))
    return [tuple(sorted((a, b))) for a, b, _ in edges]


def _best_of(mappings, current, stored) -> tuple[dict[int, int], tuple[int, int]] | None:
    best = None
    ranks = None
    for k, m in enumerate(mappings):
        if k >= MAX_MAPPINGS:
            break
        if ranks is None:
            ranks = _edge_ranks(stored, current)
        score = _agreement(current, stored, m, ranks)
        if best is None or score > best[1]:
            best = (m, score)
    return best


def match_graphs(
    current: nx.Graph,
    stored: nx.Graph,
    property_names: tuple[str, ...],
    *,
    allow_partial: bool = True,
) -> Match | None:
    """The closest unification of ``stored`` with ``current``, or None.

    Args:
        current: the current state's graph (node attr ``props``, edge attr
            ``joint`` and optionally ``config``, compared where both edges have it).
        stored: a stored experience's graph, same attributes.
        property_names: link property names, least discriminative first.
        allow_partial: also try subgraph monomorphisms in either direction.
    """
    for dropped in range(len(property_names) + 1):
        keep = tuple(property_names[dropped:])
        nm = _node_match(keep)
        if current.number_of_nodes() == stored.number_of_nodes():
            gm = isomorphism.GraphMatcher(current, stored, node_match=nm, edge_match=_edge_match)
            maps = ({s: c for c, s in m.items()} for m in gm.isomorphisms_iter())
            found = _best_of(maps, current, stored)
            if found is not None:
                return Match(found[0], True, dropped, stored.number_of_edges(), found[1])
    if not allow_partial:
        return None
    best: Match | None = None
    for dropped in range(len(property_names) + 1):
        keep = tuple(property_names[dropped:])
        nm = _node_match(keep)
        candidates = []
        # Stored structure inside the current one (experience from a smaller object).
        gm = isomorphism.GraphMatcher(current, stored, node_match=nm, edge_match=_edge_match)
        maps = ({s: c for c, s in m.items()} for m in gm.subgraph_monomorphisms_iter())
        candidates.append(_best_of(maps, current, stored))
        # Current structure inside the stored one (the stored state, more discovered).
        gm = isomorphism.GraphMatcher(stored, current, node_match=nm, edge_match=_edge_match)
        maps = (dict(m) for m in gm.subgraph_monomorphisms_iter())
        candidates.append(_best_of(maps, current, stored))
        for found in candidates:
            if found is None:
                continue
            mapping, agreement = found
            edges = sum(
                1
                for a, b in stored.edges
                if a in mapping and b in mapping and current.has_edge(mapping[a], mapping[b])
            )
            match = Match(mapping, False, dropped, edges, agreement)
            if best is None or match.rank() < best.rank():
                best = match
        if best is not None:
            return best
    return None


def _rank_bound(current: nx.Graph, stored: nx.Graph, props: int) -> tuple:
    """A lower bound on ``match_graphs(current, stored).rank()`` from the sizes alone.

    An isomorphism needs as many links and joints on both sides; a partial
    match preserves at most the smaller graph's edges and maps at most its
    links; the agreement counts at most ``props`` properties per mapped link
    and the preserved edges.
    """
    n_c, n_s = current.number_of_nodes(), stored.number_of_nodes()
    e_c, e_s = current.number_of_edges(), stored.number_of_edges()
    nodes, edges = min(n_c, n_s), min(e_c, e_s)
    exact_possible = n_c == n_s and e_c == e_s
    return (not exact_possible, 0, -edges, -nodes, -nodes * props, -edges)


def best_match(
    current: nx.Graph,
    stored_graphs: list[nx.Graph],
    property_names: tuple[str, ...],
    *,
    allow_partial: bool = True,
) -> tuple[int, Match] | None:
    """Index and match of the most closely related stored graph, or None.

    The first stored graph (by index) that unifies exactly with every property
    kept wins outright; otherwise the closest match (:meth:`Match.rank`), the
    lowest index among equals. Stored graphs are tried in the order of a lower
    bound on their rank (:func:`_rank_bound`), and the search stops once no
    graph left can beat the best match found: the answer is the one of trying
    them all in index order, found faster.
    """
    # One property bound for all: the isomorphism candidates then share a bound
    # and keep their index order.
    props = max((len(d["props"]) for g in stored_graphs for _, d in g.nodes(data=True)), default=0)
    bounds = sorted((_rank_bound(current, g, props), i) for i, g in enumerate(stored_graphs))
    best: tuple[int, Match] | None = None
    for bound, i in bounds:
        if best is not None and (bound, i) > (best[1].rank(), best[0]):
            break  # Sorted: no graph left can do better.
        m = match_graphs(current, stored_graphs[i], property_names, allow_partial=allow_partial)
        if m is None:
            continue
        if m.exact and m.dropped == 0 and not bound[0]:
            # The isomorphism candidates come first, in index order: the first exact match.
            return i, m
        if best is None or (m.rank(), i) < (best[1].rank(), best[0]):
            best = (i, m)
    return best
