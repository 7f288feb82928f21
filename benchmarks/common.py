"""Helpers shared by the simulated-scene benchmarks: recordings, truth matching, tables.

Everything here is evaluation: it reads the ground truth of a
:class:`diagrams.recording.Recording` to score what perception found.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from diagrams.recording import DEFAULT_CACHE_DIR, Recording, ScriptedPush, load_or_record
from perception.segmentation import adjusted_rand_index

__all__ = [
    "PUSH_OVERRIDES",
    "RECORDING_OPTIONS",
    "axis_ambiguous",
    "THESIS_SCENES",
    "adjusted_rand_index",
    "axis_angle_deg",
    "format_table",
    "group_names",
    "line_distance",
    "load_recordings",
    "majority_group",
    "true_relation",
]

#: The ten 3-D scenes of thesis chapter 10, in the thesis's order.
THESIS_SCENES = (
    "box_with_flap",
    "office_door",
    "refrigerator",
    "laptop",
    "cupboard",
    "shelf_on_wheels",
    "toy_train",
    "tricycle",
    "elevator",
    "drawers",
)


#: Scripted pushes that differ from :func:`diagrams.recording.default_pushes`: the laptop's
#: screen leans back past upright, so a 40-degree push tips it over and it falls shut
#: (hiding the screen and the keyboard); a 20-degree push leaves it standing. The
#: drawers: see below.
PUSH_OVERRIDES = {
    "laptop": (ScriptedPush(joint="laptop_hinge", max_turn_deg=20.0),),
    # The drawers: the default 15 cm pull reaches the bottom drawer's limit (15 cm), the
    # arm stalls there until the push times out and stays hooked on the handle, and
    # drags the free cabinet during the next push; a 10 cm pull ends and retracts. The
    # default 6 N on a 0.3 kg drawer with 1 N s/m of damping slams the top drawer into
    # its limit within 0.2 s, but 0.5 N and 0.8 N moved it under 3 mm (open: the top
    # drawer is not worked in this recording; the results tables are at 0.5 N, 0.8 N
    # gives the same rows).
    "drawers": (
        ScriptedPush(joint="drawer_bottom_slide", distance=0.10),
        ScriptedPush(joint="drawer_top_slide", method="force", force_n=0.8),
    ),
}


#: Recording options that differ from :func:`diagrams.recording.record_interaction`'s
#: defaults: the arm's approach to the box's flap (over the box, down behind the flap)
#: takes about 10 of the default 12 s push timeout, so the push itself was cut off after
#: 2 s and 10 degrees (the flap's features moved under 5 px: no relative motion).
RECORDING_OPTIONS = {
    "box_with_flap": {"push_timeout_s": 25.0},
    "drawers": {"push_timeout_s": 25.0},
}


def load_recordings(
    names: Sequence[str],
    *,
    width: int,
    height: int,
    cache_dir=DEFAULT_CACHE_DIR,
    refresh: bool = False,
    progress=print,
) -> dict[str, Recording]:
    """Loads (or records and caches) one recording per object.

    Args:
        names: catalog object names.
        width, height: camera image size, pixels (part of the cache file name).
        cache_dir: the cache folder.
        refresh: record again even when cached.
        progress: a callback for progress lines (or None).

    Returns:
        name -> recording, for the objects whose recording succeeded (a failure is
        reported through ``progress`` and skipped).
    """
    out = {}
    for name in names:
        try:
            out[name] = load_or_record(
                name,
                cache_dir=cache_dir,
                refresh=refresh,
                tag=f"{width}x{height}",
                width=width,
                height=height,
                progress=progress,
                pushes=PUSH_OVERRIDES.get(name),
                **RECORDING_OPTIONS.get(name, {}),
            )
        except (ValueError, RuntimeError) as e:
            if progress is not None:
                progress(f"{name}: recording failed: {e}")
    return out


def format_table(header: Sequence[str], rows: Sequence[Sequence], *, title: str = "") -> str:
    """A plain-text table, right-aligned columns, a rule under the header."""
    cells = [[str(c) for c in header]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return (title + "\n" if title else "") + "\n".join(lines)


def axis_angle_deg(a, b) -> float:
    """Angle between two axis lines' directions, degrees, sign-insensitive (0..90)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = abs(float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, c)))


def line_distance(p1, a1, p2, a2) -> float:
    """Distance between two 3-D lines (point, direction), in the points' units.

    For (nearly) parallel lines: the distance of ``p2`` from line 1. Otherwise the
    common-normal length. (Evaluation of a revolute axis: both lines nearly agree.)
    """
    p1, a1, p2, a2 = (np.asarray(v, dtype=float) for v in (p1, a1, p2, a2))
    a1 = a1 / np.linalg.norm(a1)
    a2 = a2 / np.linalg.norm(a2)
    n = np.cross(a1, a2)
    d = p2 - p1
    if np.linalg.norm(n) < 1e-3:
        return float(np.linalg.norm(d - (d @ a1) * a1))
    return float(abs(d @ n) / np.linalg.norm(n))


def group_names(recording: Recording, groups: dict[int, int] | None = None) -> dict[int, str]:
    """Moving-group id -> a readable name (its bodies' names; group 0 is "static")."""
    groups = recording.moving_groups() if groups is None else groups
    names: dict[int, list[str]] = {}
    for name, index in zip(recording.body_names, recording.body_indices, strict=True):
        g = groups[int(index)]
        if g != 0:
            names.setdefault(g, []).append(name)
    out = {0: "static"}
    out.update({g: "+".join(v) for g, v in names.items()})
    return out


def majority_group(true_groups: np.ndarray, rows: np.ndarray) -> tuple[int, float]:
    """The most common true group of ``rows`` and its share."""
    rows = np.asarray(rows, dtype=np.int64)
    if rows.size == 0:
        return -1, 0.0
    values, counts = np.unique(true_groups[rows], return_counts=True)
    k = int(np.argmax(counts))
    return int(values[k]), float(counts[k] / rows.size)


def axis_ambiguous(recording: Recording, *, tolerance_m: float = 0.005) -> np.ndarray:
    """(N,) True for features that no motion can assign to their true body (evaluation).

    A feature near a joint axis moves with both bodies of the joint: when the true
    motion of another moving group carries the feature's first-frame point (its
    depth-measured 3-D position) within ``tolerance_m`` of where its own group's true
    motion carries it, in every frame where it is tracked, its motion cannot tell the
    two groups apart (on a 20-degree hinge turn, the features within 1.4 cm of the
    axis). Uses the recording's ground-truth body poses; never part of perception.

    Args:
        recording: the recording.
        tolerance_m: the distance, metres.

    Returns:
        (N,) bool over the recording's features (False where the feature has no depth
        in its first frame).
    """
    tracks = recording.tracks
    n, num_t = tracks.num_features, tracks.num_frames
    groups = recording.moving_groups()
    truth = recording.true_groups()
    # One pose trajectory per group: a member body's (the group is rigid), the static
    # group the identity.
    poses = {0: np.tile(np.eye(4), (num_t, 1, 1))}
    for b, index in enumerate(recording.body_indices):
        poses.setdefault(groups[int(index)], recording.body_poses[b])
    out = np.zeros(n, dtype=bool)
    if tracks.xyz is None or len(poses) < 2:
        return out
    first = np.argmax(tracks.valid, axis=1)
    p_C = tracks.xyz[np.arange(n), first]
    p_W = p_C @ tracks.X_WC[:3, :3].T + tracks.X_WC[:3, 3]
    has = np.all(np.isfinite(p_W), axis=1) & tracks.valid.any(axis=1)
    moved = {}
    for g, X in poses.items():
        # D(t) = X(t) X(first)^-1 applied to each feature's point: (N, T, 3).
        inv = np.linalg.inv(X[first])  # (N, 4, 4)
        q = np.einsum("nij,nj->ni", inv[:, :3, :3], np.nan_to_num(p_W)) + inv[:, :3, 3]
        moved[g] = np.einsum("tij,nj->nti", X[:, :3, :3], q) + X[None, :, :3, 3]
    for i in np.flatnonzero(has):
        g = int(truth[i])
        if g not in moved:
            continue
        seen = tracks.valid[i]
        for h, m in moved.items():
            if h == g:
                continue
            gap = np.linalg.norm(m[i, seen] - moved[g][i, seen], axis=1)
            if gap.size and gap.max() < tolerance_m:
                out[i] = True
                break
    return out


def true_relation(recording: Recording, groups: dict[int, int], g1: int, g2: int):
    """The true relation between two moving groups.

    Returns:
        (type, joint): "rigid" (same group), the type of a one-degree-of-freedom joint
        joining a body of one group to a body of the other (and that joint's ground
        truth), "rigid" for a weld between them, else ("disconnected", None).
    """
    if g1 == g2:
        return "rigid", None
    truth = recording.truth
    index = {b.name: b.body_index for b in truth.bodies}

    def group_of(name: str) -> int:
        if name == "world" or name not in index:
            return 0
        return groups.get(index[name], 0)

    found = None
    for j in truth.joints:
        ends = {group_of(j.parent), group_of(j.child)}
        if ends == {g1, g2}:
            if j.type in ("revolute", "prismatic"):
                return j.type, j
            if j.type == "rigid":
                found = ("rigid", j)
    return found if found is not None else ("disconnected", None)
