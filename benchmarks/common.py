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
#: (hiding the screen and the keyboard); a 20-degree push leaves it standing.
PUSH_OVERRIDES = {
    "laptop": (ScriptedPush(joint="laptop_hinge", max_turn_deg=20.0),),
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
