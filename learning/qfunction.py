"""Instance-based Q-function over relational states, with exploration (thesis 11.3).

Experiences ``<s, a, r>`` are stored uninstantiated: the state as an anonymous
graph (vertices 0..n-1) and the action as (vertex, alpha). Retrieval unifies the
current state with the stored ones (:mod:`learning.matching`); only the most
closely related stored state is used, and its actions are instantiated through
the match. Updates follow Q-learning,
``Q(s, a) <- (1 - alpha) Q(s, a) + alpha (r + gamma max_a' Q(s', a'))``;
an exact match updates the stored instance, otherwise a new instance is added.
The bootstrap ``max_a' Q(s', a')`` is taken only from a stored state that
unifies with ``s'`` exactly (0 otherwise): a partial match would back up the
values of another structure, and with a discount those grow without a reward
behind them.

Action choice: with ``phi`` the share of available actions that have
experience, explore (an untried action, uniformly) when ``U(0, 1) < exp(-beta
phi)`` (beta = 2, as the thesis); otherwise Interval Estimation (Kaelbling)
picks the experienced action with the highest upper confidence bound on Q.

The table saves to and loads from versioned JSON, written atomically (an
edge with a joint configuration attribute has it as a fifth field).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx
import numpy as np

from learning.matching import Match, best_match
from learning.relational_state import ACTIONS, RelationalState

__all__ = ["ActionValue", "Experience", "InstanceQFunction", "QConfig"]

FORMAT = "ipm-experience"
VERSION = 1


@dataclass(frozen=True, kw_only=True)
class QConfig:
    """Learning parameters.

    Attributes:
        learning_rate: alpha of the Q update, in (0, 1].
        discount: gamma; 0 is the thesis's one-step horizon, > 0 looks ahead.
        beta: exploration constant of exp(-beta * phi) (thesis: 2).
        ie_z: z-value of the Interval Estimation upper bound (1.96: 95%).
        prior_std: reward spread assumed for an action tried only once.
        optimistic_untried: Interval Estimation also ranks the untried actions,
            at the widest interval, ``ie_z * prior_std`` above a value of 0
            (Kaelbling's IE: nothing known, everything possible). Off (the
            thesis: IE picks among the experienced actions), a state whose tried
            actions earned nothing is pushed the same way again until their
            upper bounds shrink; on, an untried action wins over them.
    """

    learning_rate: float = 0.5
    discount: float = 0.0
    beta: float = 2.0
    ie_z: float = 1.96
    prior_std: float = 1.0
    optimistic_untried: bool = False

    def __post_init__(self):
        if not 0 < self.learning_rate <= 1:
            raise ValueError(f"learning_rate: expected in (0, 1], got {self.learning_rate}")
        if not 0 <= self.discount < 1:
            raise ValueError(f"discount: expected in [0, 1), got {self.discount}")
        if self.beta < 0:
            raise ValueError(f"beta: expected >= 0, got {self.beta}")
        if self.ie_z < 0 or self.prior_std <= 0:
            raise ValueError(
                f"ie_z, prior_std: expected >= 0 and > 0, got {self.ie_z}, {self.prior_std}"
            )


@dataclass
class Experience:
    """One stored state with the values of the actions tried in it."""

    graph: nx.Graph
    # (vertex, alpha) -> [q, n, sum_r, sum_r2]
    values: dict[tuple[int, str], list[float]] = field(default_factory=dict)


@dataclass(frozen=True)
class ActionValue:
    """What experience says of one instantiated action.

    Attributes:
        q: the estimated value.
        n: how often it was tried in the matched stored state.
        upper: Interval Estimation upper bound.
    """

    q: float
    n: int
    upper: float


class InstanceQFunction:
    """The instance-based Q table with unification, exploration and persistence."""

    def __init__(self, *, config: QConfig = QConfig(), property_names=("size",)):
        self.config = config
        self.property_names = tuple(property_names)
        self.experiences: list[Experience] = []
        # The last lookups: (state fingerprint, stored states then) -> result. A
        # trial looks a state up to choose and again to learn; updates change
        # only values, and a new stored state invalidates the entry.
        self._lookups: dict[tuple, tuple[int, Match] | None] = {}

    # -- retrieval ---------------------------------------------------------------------------
    @staticmethod
    def _fingerprint(graph: nx.Graph) -> tuple:
        return (
            tuple(sorted((n, d["props"]) for n, d in graph.nodes(data=True))),
            tuple(
                sorted(
                    (min(a, b), max(a, b), tuple(sorted(d.items())))
                    for a, b, d in graph.edges(data=True)
                )
            ),
        )

    def _lookup(self, state: RelationalState) -> tuple[int, Match] | None:
        if not self.experiences:
            return None
        key = (self._fingerprint(state.graph), tuple(map(id, self.experiences)))
        if key not in self._lookups:
            graphs = [e.graph for e in self.experiences]
            if len(self._lookups) >= 4:
                self._lookups.pop(next(iter(self._lookups)))
            self._lookups[key] = best_match(state.graph, graphs, self.property_names)
        return self._lookups[key]

    def values(self, state: RelationalState) -> dict[tuple[int, str], ActionValue]:
        """Instantiated action values for ``state`` from the closest stored state."""
        found = self._lookup(state)
        if found is None:
            return {}
        index, match = found
        out: dict[tuple[int, str], ActionValue] = {}
        for (vertex, alpha), (q, n, s1, s2) in self.experiences[index].values.items():
            if vertex not in match.mapping:
                continue  # The stored action's link is not part of the match.
            out[(match.mapping[vertex], alpha)] = ActionValue(q, int(n), self._upper(q, n, s1, s2))
        return out

    def _upper(self, q: float, n: float, s1: float, s2: float) -> float:
        if n >= 2:
            var = max(0.0, (s2 - s1 * s1 / n) / (n - 1))
            std = math.sqrt(var) if var > 0 else self.config.prior_std / math.sqrt(n)
        else:
            std = self.config.prior_std
        return q + self.config.ie_z * std / math.sqrt(max(n, 1.0))

    def max_value(self, state: RelationalState, *, exact_only: bool = False) -> float:
        """max_a Q(state, a) from the closest stored state (0 without experience).

        Args:
            state: the state.
            exact_only: use a stored state only if it unifies with ``state`` by an
                isomorphism (link properties may be dropped); otherwise 0. The
                bootstrap of :meth:`update` uses this: a partial match instantiates
                the values of another structure, and backing those up makes
                values grow without a reward behind them.
        """
        if exact_only:
            found = self._lookup(state)
            if found is None or not found[1].exact:
                return 0.0
        vals = self.values(state)
        return max((v.q for v in vals.values()), default=0.0)

    # -- choice ------------------------------------------------------------------------------
    def choose(
        self, state: RelationalState, rng: np.random.Generator, *, links=None
    ) -> tuple[int, str, bool]:
        """Picks ``(link, alpha, explored)`` for ``state``.

        Args:
            state: the current relational state (must have at least one link).
            rng: the random generator (exploration and ties).
            links: the links that may be acted on (default: every link except
                the background).

        Raises:
            ValueError: if there is no link to act on.
        """
        if links is None:
            links = [n for n in state.links if n != state.background]
        links = sorted(int(n) for n in links)
        unknown = [n for n in links if n not in state.graph]
        if unknown:
            raise ValueError(f"links: {unknown} are not links of the state {state.links}")
        if not links:
            raise ValueError("state: no link to act on (the model has no movable link)")
        actions = [(n, a) for n in links for a in ACTIONS]
        vals = {k: v for k, v in self.values(state).items() if k in set(actions)}
        phi = len(vals) / len(actions)
        untried = [a for a in actions if a not in vals]
        explore = not vals or (untried and rng.uniform() < math.exp(-self.config.beta * phi))
        if explore:
            pool = untried if untried else actions
            link, alpha = pool[int(rng.integers(len(pool)))]
            return link, alpha, True
        uppers = {k: v.upper for k, v in vals.items()}
        if self.config.optimistic_untried:
            uppers.update({a: self.config.ie_z * self.config.prior_std for a in untried})
        best = max(uppers.values())
        ties = sorted(k for k, u in uppers.items() if u >= best - 1e-12)
        link, alpha = ties[int(rng.integers(len(ties)))]
        return link, alpha, False

    def exploration_probability(self, state: RelationalState, *, links=None) -> float:
        """exp(-beta * phi) for ``state``: the chance that ``choose`` explores."""
        if links is None:
            links = [n for n in state.links if n != state.background]
        actions = {(n, a) for n in links for a in ACTIONS}
        phi = len(set(self.values(state)) & actions) / max(len(actions), 1)
        return math.exp(-self.config.beta * phi)

    # -- learning ----------------------------------------------------------------------------
    def update(
        self,
        state: RelationalState,
        link: int,
        alpha: str,
        reward: float,
        next_state: RelationalState | None = None,
    ) -> float:
        """Q-learning update of ``(state, A(link, alpha))``; returns the new Q value.

        The target is ``reward + discount * max_a' Q(next_state, a')``, the max
        over a stored state that unifies exactly with ``next_state`` (0 when none
        does, and when ``next_state`` is None: the end of a trial).

        Raises:
            ValueError: if ``link`` is not a link of ``state`` or ``alpha`` not an action.
        """
        if link not in state.graph:
            raise ValueError(f"link: {link} is not a link of the state {state.links}")
        if alpha not in ACTIONS:
            raise ValueError(f"alpha: expected one of {ACTIONS}, got {alpha!r}")
        if not math.isfinite(reward):
            raise ValueError(f"reward: expected a finite number, got {reward}")
        future = 0.0
        if next_state is not None and self.config.discount > 0:
            future = self.max_value(next_state, exact_only=True)
        target = float(reward) + self.config.discount * future
        found = self._lookup(state)
        if found is not None and found[1].exact and found[1].dropped == 0:
            index, match = found
            inverse = {c: s for s, c in match.mapping.items()}
            key = (inverse[link], alpha)
            entry = self.experiences[index].values.get(key)
            if entry is None:
                entry = [target, 0.0, 0.0, 0.0]
            else:
                lr = self.config.learning_rate
                entry[0] = (1 - lr) * entry[0] + lr * target
            entry[1] += 1
            entry[2] += target
            entry[3] += target * target
            self.experiences[index].values[key] = entry
            return entry[0]
        graph, mapping = state.canonical()
        exp = Experience(graph=graph)
        exp.values[(mapping[link], alpha)] = [target, 1.0, target, target * target]
        self.experiences.append(exp)
        return target

    # -- persistence -------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "property_names": list(self.property_names),
            "config": {
                "learning_rate": self.config.learning_rate,
                "discount": self.config.discount,
                "beta": self.config.beta,
                "ie_z": self.config.ie_z,
                "prior_std": self.config.prior_std,
                "optimistic_untried": self.config.optimistic_untried,
            },
            "experiences": [
                {
                    "nodes": [
                        [int(n), [list(p) for p in d["props"]]] for n, d in e.graph.nodes(data=True)
                    ],
                    "edges": [
                        [int(a), int(b), d["joint"], int(d.get("order", 0))]
                        + ([str(d["config"])] if "config" in d else [])
                        for a, b, d in e.graph.edges(data=True)
                    ],
                    "values": [[int(v), a, *vals] for (v, a), vals in e.values.items()],
                }
                for e in self.experiences
            ],
        }

    def save(self, path: str | os.PathLike) -> None:
        """Writes the table to ``path`` atomically (a temporary file, then rename)."""
        path = Path(path)
        text = json.dumps(self.to_json(), indent=1)
        fd, tmp = tempfile.mkstemp(prefix=".experience-", dir=path.parent or ".")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def load(cls, path: str | os.PathLike) -> InstanceQFunction:
        """Reads a table written by :meth:`save`.

        Raises:
            ValueError: naming the file, if it is not valid JSON, not an ipm
                experience table, of another version, or malformed. The file is
                never modified.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as e:
            raise ValueError(f"experience file {path}: cannot be read: {e.strerror}") from e
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"experience file {path}: not valid JSON ({e})") from e
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"experience file {path}: not an ipm experience table")
        if data.get("version") != VERSION:
            raise ValueError(
                f"experience file {path}: version {data.get('version')!r}, expected {VERSION}"
            )
        try:
            q = cls(config=QConfig(**data["config"]), property_names=data["property_names"])
            for e in data["experiences"]:
                g = nx.Graph()
                for n, props in e["nodes"]:
                    g.add_node(int(n), props=tuple((str(k), str(v)) for k, v in props))
                for edge in e["edges"]:
                    if len(edge) not in (4, 5):
                        raise ValueError(f"an edge has {len(edge)} fields, expected 4 or 5")
                    a, b, joint, order = edge[:4]
                    if joint not in ("R", "P", "D"):
                        raise ValueError(f"unknown joint label {joint!r}")
                    g.add_edge(int(a), int(b), joint=joint, order=int(order))
                    if len(edge) == 5:  # the joint configuration attribute
                        g.edges[int(a), int(b)]["config"] = str(edge[4])
                values = {}
                for v, a, qv, n, s1, s2 in e["values"]:
                    if a not in ACTIONS or int(v) not in g:
                        raise ValueError(f"bad action ({v}, {a!r})")
                    values[(int(v), a)] = [float(qv), float(n), float(s1), float(s2)]
                q.experiences.append(Experience(graph=g, values=values))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"experience file {path}: malformed ({e})") from e
        return q
