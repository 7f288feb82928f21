"""The relational state of thesis chapter 11: links as vertices, joints as labelled edges.

A :class:`RelationalState` abstracts a perceived :class:`~perception.evidence.KinematicModel`
to what matters for choosing the next push: how many links there are, their
properties (size by default; more are pluggable) and which joints (``R``
revolute, ``P`` prismatic, ``D`` disconnected) relate them. Positions,
orientations and configurations are dropped on purpose: that is what lets
experience gathered on one pair of scissors apply to every other.

Rigid joints are not relations between links: bodies perceived as rigidly
connected are contracted into one link (the over-segmentation case).

The state prints in the thesis's nested notation, the joint discovered first
nested deepest, e.g. ``D(l_b, R(L(s, f_1), L(l, f_2)))``.

Beyond the thesis, an optional *joint configuration* attribute on the edges
(``config``, e.g. ``"c1"``: how far the joint has moved from where it was at the
start of the trial, see :func:`joint_displacement_level`) lets a multi-step
planner tell a bolt slid halfway from a bolt at rest. It is off by default (the
thesis's state), is compared by matching when present, prints as
``P[c1](...)`` and is never counted as a discovery by :func:`discovery_reward`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from perception.evidence import DiscoveredBody, DiscoveredJoint, KinematicModel
from planning.push_primitives import ACTIONS as PRIMITIVE_ACTIONS

__all__ = [
    "ACTIONS",
    "JOINT_LABELS",
    "RelationalState",
    "JointConfiguration",
    "discovery_reward",
    "joint_displacement_level",
    "link_size",
    "state_from_model",
]

#: The thesis's six actions A(L, alpha): push or pull along the link's two major
#: axes, or at 45 degrees to them (the primitives of ``planning.push_primitives``).
ACTIONS = PRIMITIVE_ACTIONS

#: Edge labels of the relational graph, by perceived joint type.
JOINT_LABELS = {"revolute": "R", "prismatic": "P", "disconnected": "D"}


def link_size(body: DiscoveredBody, *, large_above: float = 0.12) -> str:
    """The thesis's one link property: ``"s"`` (small) or ``"l"`` (large).

    Args:
        body: a perceived body; its extent is the largest spread of its points
            along their principal axes (max minus min), in the model's units.
        large_above: extent above which a link is large (metres for metric
            models; set it in the model's units otherwise).
    """
    if body.points.shape[0] < 2:
        return "s"
    centred = body.points - body.points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    extents = np.ptp(centred @ vt.T, axis=0)
    return "l" if float(extents.max()) > large_above else "s"


@dataclass(frozen=True, kw_only=True)
class JointConfiguration:
    """Bins of :func:`joint_displacement_level`.

    Attributes:
        prismatic_step: width of a displacement bin of a prismatic joint, m.
        revolute_step: width of a displacement bin of a revolute joint, rad.
        levels: number of bins; the last one is open-ended.
    """

    prismatic_step: float = 0.01
    revolute_step: float = 0.15
    levels: int = 3

    def __post_init__(self):
        for name in ("prismatic_step", "revolute_step"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a finite positive step, got {value}")
        if self.levels < 2:
            raise ValueError(f"levels: expected >= 2 bins, got {self.levels}")


def joint_displacement_level(
    joint: DiscoveredJoint, config: JointConfiguration = JointConfiguration()
) -> str:
    """How far a perceived joint now is from its first observed coordinate, binned.

    The perceived coordinate ``q`` is relative to the first frame of the
    evidence (the start of the trial); its last value's magnitude, divided by
    the step of the joint's type and capped, names the bin: ``"c0"`` (within
    one step of the start), ``"c1"``, ... ``"c{levels-1}"``. The sign is not
    used (a perceived axis has no preferred direction). A joint without ``q``
    is ``"c0"``.

    Args:
        joint: a revolute or prismatic perceived joint of a metric model
            (``q`` in rad or m).
        config: the bins.

    Raises:
        ValueError: for a joint that is not revolute or prismatic.
    """
    if joint.type not in ("revolute", "prismatic"):
        raise ValueError(f"joint: expected a revolute or prismatic joint, got {joint.type!r}")
    if joint.q is None or joint.q.size == 0 or not np.isfinite(joint.q[-1]):
        return "c0"
    step = config.prismatic_step if joint.type == "prismatic" else config.revolute_step
    return f"c{min(int(abs(float(joint.q[-1])) / step), config.levels - 1)}"


#: Property name -> function of a body. Ordered from the least to the most
#: discriminative: unification drops properties from the front first.
DEFAULT_PROPERTIES: Mapping[str, Callable[[DiscoveredBody], str]] = {"size": link_size}


@dataclass(frozen=True)
class RelationalState:
    """A labelled graph of links and joints.

    Attributes:
        graph: undirected ``networkx.Graph``; node = link id (int), node
            attribute ``props`` a tuple of ``(name, value)`` pairs; edge
            attribute ``joint`` in {"R", "P", "D"} and ``order`` (discovery index).
        property_names: the names of the link properties, least discriminative first.
        background: the id of the background (static) link, or None.
    """

    graph: nx.Graph
    property_names: tuple[str, ...] = ("size",)
    background: int | None = None
    members: Mapping[int, tuple[int, ...]] = field(default_factory=dict)

    @classmethod
    def from_edges(
        cls,
        links: Mapping[int, Mapping[str, str]],
        edges: Sequence[tuple[int, int, str]],
        *,
        background: int | None = None,
        property_names: tuple[str, ...] = ("size",),
    ) -> RelationalState:
        """Builds a state by hand: ``links`` id -> properties, ``edges`` in discovery order.

        An edge is ``(a, b, label)`` or ``(a, b, label, config)`` with a joint
        configuration attribute (see :func:`joint_displacement_level`).

        Raises:
            ValueError: for an edge label other than R, P, D or an unknown link.
        """
        graph = nx.Graph()
        for n, props in links.items():
            graph.add_node(int(n), props=tuple((k, props[k]) for k in property_names if k in props))
        for rank, edge in enumerate(edges):
            a, b, label = edge[:3]
            if label not in ("R", "P", "D"):
                raise ValueError(f"edges[{rank}]: expected a label R, P or D, got {label!r}")
            for end in (a, b):
                if end not in graph:
                    raise ValueError(f"edges[{rank}]: link {end} is not in links {sorted(links)}")
            graph.add_edge(int(a), int(b), joint=label, order=rank)
            if len(edge) > 3 and edge[3] is not None:
                graph.edges[int(a), int(b)]["config"] = str(edge[3])
        if background is not None and background not in graph:
            raise ValueError(f"background: link {background} is not in links {sorted(links)}")
        return cls(graph=graph, property_names=tuple(property_names), background=background)

    @property
    def links(self) -> list[int]:
        return sorted(self.graph.nodes)

    @property
    def num_links(self) -> int:
        return self.graph.number_of_nodes()

    def joint_labels(self) -> list[str]:
        return sorted(d["joint"] for _, _, d in self.graph.edges(data=True))

    def props(self, link: int) -> dict[str, str]:
        return dict(self.graph.nodes[link]["props"])

    def canonical(self) -> tuple[nx.Graph, dict[int, int]]:
        """The graph relabelled 0..n-1 (sorted ids) and the map old id -> new id.

        Experiences are stored with these anonymous vertices ("uninstantiated").
        """
        mapping = {old: new for new, old in enumerate(self.links)}
        return nx.relabel_nodes(self.graph, mapping, copy=True), mapping

    def notation(self) -> str:
        """The thesis's nested notation; the first discovered joint nests deepest."""
        term: dict[int, str] = {}
        group: dict[int, int] = {}
        for n in self.links:
            term[n] = self._link_term(n)
            group[n] = n
        edges = sorted(self.graph.edges(data=True), key=lambda e: (e[2]["order"], e[0], e[1]))

        def find(n: int) -> int:
            while group[n] != n:
                n = group[n]
            return n

        for a, b, data in edges:
            ga, gb = find(a), find(b)
            label = data["joint"] + (f"[{data['config']}]" if "config" in data else "")
            if ga == gb:  # A kinematic loop: name the closing link again.
                term[ga] = f"{label}({term[ga]}, {self._link_term(b)})"
                continue
            term[ga] = f"{label}({term[ga]}, {term[gb]})"
            group[gb] = ga
            del term[gb]
        roots = sorted(term)
        if len(roots) == 1:
            return term[roots[0]]
        # Links with no perceived relation yet are listed side by side.
        return ", ".join(term[r] for r in roots)

    def _link_term(self, n: int) -> str:
        if n == self.background:
            return "l_b"
        props = self.props(n)
        if not props:
            return f"l_{n}"
        values = ", ".join(props[name] for name in self.property_names if name in props)
        return f"L({values}, f_{n})"

    def __str__(self) -> str:
        return self.notation()


def state_from_model(
    model: KinematicModel,
    *,
    properties: Mapping[str, Callable[[DiscoveredBody], str]] = DEFAULT_PROPERTIES,
    discovery_order: Sequence[int] | None = None,
    joint_configuration: Callable[[DiscoveredJoint], str] | None = None,
) -> RelationalState:
    """Abstracts a perceived kinematic model to its relational state.

    Args:
        model: the perceived model. Bodies become links (rigidly joined bodies
            are contracted into one link whose id is the smallest body id); the
            root body, if it is a body, is the background link.
        properties: link property functions, least discriminative first.
        discovery_order: indices into ``model.joints`` in the order they were
            discovered (default: the model's order).
        joint_configuration: None (the thesis's state) or a function of a
            revolute or prismatic perceived joint giving its edge's ``config``
            attribute, e.g. :func:`joint_displacement_level`. Disconnections
            get none.

    Raises:
        ValueError: if ``model`` has no bodies or ``discovery_order`` is not a
            permutation of the joint indices.
    """
    if not model.bodies:
        raise ValueError("model: expected at least one body, got an empty model")
    order = list(range(len(model.joints))) if discovery_order is None else list(discovery_order)
    if sorted(order) != list(range(len(model.joints))):
        raise ValueError(
            f"discovery_order: expected a permutation of 0..{len(model.joints) - 1}, got {order}"
        )
    # Contract rigid joints with a union-find over body ids.
    parent = {b.id: b.id for b in model.bodies}

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for j in model.joints:
        if j.type == "rigid" and j.parent in parent and j.child in parent:
            a, b = find(j.parent), find(j.child)
            parent[max(a, b)] = min(a, b)
    members: dict[int, list[int]] = {}
    for b in model.bodies:
        members.setdefault(find(b.id), []).append(b.id)

    graph = nx.Graph()
    for link, ids in members.items():
        points = np.vstack([model.body(i).points for i in ids])
        merged = DiscoveredBody(id=link, points=points, feature_ids=np.full(len(points), -1))
        props = tuple((name, fn(merged)) for name, fn in properties.items())
        graph.add_node(link, props=props)
    for rank, index in enumerate(order):
        j = model.joints[index]
        if j.type == "rigid" or j.parent not in parent or j.child not in parent:
            continue  # Rigid: contracted. World (-1): not a link of the state.
        a, b = find(j.parent), find(j.child)
        if a == b or graph.has_edge(a, b):
            continue
        graph.add_edge(a, b, joint=JOINT_LABELS[j.type], order=rank)
        if joint_configuration is not None and j.type in ("revolute", "prismatic"):
            graph.edges[a, b]["config"] = str(joint_configuration(j))
    background = find(model.root) if model.root in parent else None
    return RelationalState(
        graph=graph,
        property_names=tuple(properties),
        background=background,
        members={k: tuple(v) for k, v in members.items()},
    )


def discovery_reward(before: RelationalState | None, after: RelationalState) -> int:
    """The thesis's reward: links, link properties and joints newly discovered.

    A change of a joint's configuration attribute is not a discovery and earns
    nothing.

    Links and joints are counted (joints per label: a new ``R`` counts once even
    if the links were renumbered); link properties count the (property, value)
    pairs the new state has beyond the old one.
    """
    if before is None:
        before = RelationalState(graph=nx.Graph(), property_names=after.property_names)
    new_links = max(0, after.num_links - before.num_links)

    def multiset(items: list) -> dict:
        counts: dict = {}
        for x in items:
            counts[x] = counts.get(x, 0) + 1
        return counts

    def gained(old: dict, new: dict) -> int:
        return sum(max(0, c - old.get(k, 0)) for k, c in new.items())

    new_joints = gained(multiset(before.joint_labels()), multiset(after.joint_labels()))
    props_before = multiset([p for n in before.links for p in before.graph.nodes[n]["props"]])
    props_after = multiset([p for n in after.links for p in after.graph.nodes[n]["props"]])
    new_props = gained(props_before, props_after)
    return int(new_links + new_props + new_joints)
