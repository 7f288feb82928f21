"""The ``report.json`` of ``ipm explore`` and ``ipm analyze``: schema, writer, validator.

One schema for both commands (``"schema": "ipm.report"``, ``"version": 1``). Lengths are
metres, angles radians unless a key ends in ``_deg``; times are seconds. Top-level keys:

* ``schema``, ``version``: identify the format.
* ``command``: "explore" or "analyze"; ``mode``: "rgbd" or "monocular".
* ``frame``: "world" (explore) or "camera" (analyze): the frame of every point and axis.
* ``scale_known``: False in monocular mode (lengths only up to a common scale).
* ``object``: the object explored (catalog name or model file), or the input file.
* ``model_ok``, ``message``: whether a kinematic model was found, and the perception's
  message (what is missing).
* ``bodies``: list of ``{"id", "static", "num_points", "centroid": [x, y, z]}``.
* ``features``: every tracked feature, ``{"interaction", "id", "body", "uv": [u, v],
  "color": [r, g, b]}``: ``uv`` is its first tracked position (pixels), ``body`` the model
  body id it was assigned to, -1 when discarded.
* ``joints``: list of ``{"parent", "child", "type", "confidences": {"rigid", "prismatic",
  "revolute", "disconnected"}, "axis": [3] or null, "point": [3] or null,
  "q_range": [min, max], "evidence"}`` (the observed range, rad or m, relative to the
  first frame; ``evidence``: why a joint has its type across interactions, e.g. a free body
  whose pushes turned it about different pivots, "" otherwise).
* ``interactions``: list of ``{"index", "action", "link", "phase", "status", "moved",
  "sim_time_s", "num_features", "num_frames", "num_bodies", "times_s": {stage: s}}``
  (``moved``: whether the push moved anything in view, null when no push was made).
* ``pushes_used``: how many pushes were made; ``stop_reason``: why the loop stopped.
* ``stage_times_s``: the summed wall time of each stage; ``wall_time_s``: the whole run.
* ``ground_truth``: null, or (explore on a simulated object) ``{"bodies": {id: name},
  "joints": [{"name", "type", "parent", "child", "found", "discovered_type",
  "type_correct", "axis_error_deg", "point_error_m"}], "structure_correct",
  "unmoved_free_bodies": [names]}`` (free bases no push moved: judged as fixed to the
  world, see :func:`unmoved_free_bodies`).
* ``files``: names of the other files written next to the report.

:func:`write_report` validates and writes atomically (a temporary file in the same folder,
then a rename), so a reader never sees a partial report.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from perception.evidence import JOINT_TYPES, KinematicModel

__all__ = [
    "REPORT_SCHEMA",
    "REPORT_VERSION",
    "bodies_to_json",
    "build_report",
    "features_to_json",
    "confidence_table",
    "ground_truth_body_names",
    "ground_truth_errors",
    "joints_to_json",
    "unmoved_free_bodies",
    "validate_report",
    "write_report",
]

REPORT_SCHEMA = "ipm.report"
REPORT_VERSION = 1

#: Required top-level keys and their JSON types (``None`` allowed where listed).
_TOP = {
    "schema": (str,),
    "version": (int,),
    "command": (str,),
    "mode": (str,),
    "frame": (str,),
    "scale_known": (bool,),
    "object": (str,),
    "model_ok": (bool,),
    "message": (str,),
    "bodies": (list,),
    "features": (list,),
    "joints": (list,),
    "interactions": (list,),
    "pushes_used": (int,),
    "stop_reason": (str,),
    "stage_times_s": (dict,),
    "wall_time_s": (float, int),
    "ground_truth": (dict, type(None)),
    "files": (list,),
}


def _vec(v) -> list[float] | None:
    a = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(a)):
        return None
    return [float(x) for x in a]


def bodies_to_json(model: KinematicModel) -> list[dict]:
    """The model's bodies as report entries."""
    out = []
    for b in model.bodies:
        out.append(
            {
                "id": int(b.id),
                "static": bool(b.static),
                "num_points": int(b.points.shape[0]),
                "centroid": _vec(b.points.mean(axis=0)) if len(b.points) else None,
            }
        )
    return out


def joints_to_json(model: KinematicModel) -> list[dict]:
    """The model's joints as report entries."""
    out = []
    for j in model.joints:
        out.append(
            {
                "parent": int(j.parent),
                "child": int(j.child),
                "type": j.type,
                "confidences": {
                    name: float(c) for name, c in zip(JOINT_TYPES, j.confidences, strict=True)
                },
                "axis": _vec(j.axis),
                "point": _vec(j.point),
                "q_range": [float(j.q_range[0]), float(j.q_range[1])],
                "evidence": j.evidence,
            }
        )
    return out


def confidence_table(model: KinematicModel) -> str:
    """A printable table: one row per pair of bodies joined in the model.

    Columns: parent, child, the four confidences (rigid, prismatic, revolute,
    disconnected) and the chosen type.
    """
    header = ["parent", "child", *JOINT_TYPES, "type"]
    rows = [header]
    for j in model.joints:
        rows.append([str(j.parent), str(j.child), *(f"{c:.2f}" for c in j.confidences), j.type])
    if len(rows) == 1:
        return "(no joints: " + (model.message or "no model") + ")"
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def ground_truth_body_names(records, truth) -> dict[int, str]:
    """Which true body each discovered body is: majority of its features' labels.

    For evaluation only. Each feature's first tracked pixel is looked up in the label
    image recorded at the start of its interaction.

    Args:
        records: the loop's ``InteractionRecord`` list (tracks, labels, label images).
        truth: the object's ``ObjectGroundTruth``.

    Returns:
        discovered body id -> true body name ("world" for pixels of no object body).
    """
    votes: dict[int, Counter] = {}
    names = truth.label_names()
    for rec in records:
        image = rec.first_label_image
        if image is None or rec.tracks.num_features == 0:
            continue
        h, w = image.shape
        valid = rec.tracks.valid
        first = np.argmax(valid, axis=1)
        for r in range(rec.tracks.num_features):
            body = int(rec.labels[r])
            if body < 0 or not valid[r].any():
                continue
            u, v = rec.tracks.uv[r, first[r]]
            ui, vi = int(round(u)), int(round(v))
            if not (0 <= ui < w and 0 <= vi < h):
                continue
            name = names.get(int(image[vi, ui]), "world")
            votes.setdefault(body, Counter())[name] += 1
    return {b: c.most_common(1)[0][0] for b, c in votes.items()}


def _angle_deg(a, b) -> float:
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(abs(a @ b), 0.0, 1.0))))


def _line_distance(p, q, axis) -> float:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    d = np.asarray(p, float) - np.asarray(q, float)
    return float(np.linalg.norm(d - (d @ axis) * axis))


def unmoved_free_bodies(truths, *, translation_m: float = 0.01, rotation_deg: float = 5.0):
    """The free bases of an object that no interaction moved (evaluation only).

    A *free base* is a body whose joint to the world is "disconnected" (an object lying
    loose on the table: the laptop's keyboard, the set of drawers' cabinet). One that
    never moved relative to the table in any interaction cannot be told from the table by
    any interactive perception; :func:`ground_truth_errors` then judges it as fixed to
    the world.

    Args:
        truths: the object's ``ObjectGroundTruth`` before the first interaction and after
            each one (at least one).
        translation_m: a base moved when its origin moved more than this between two
            consecutive truths, m.
        rotation_deg: ... or it turned by more than this, degrees.

    Returns:
        The names of the free bases that never moved.

    Raises:
        ValueError: no truths, or truths of different bodies.
    """
    truths = list(truths)
    if not truths:
        raise ValueError("truths: expected at least one ObjectGroundTruth, got none")
    first = truths[0]
    free = {j.child for j in first.joints if j.type == "disconnected" and j.parent == "world"}
    names = {b.name for b in first.bodies}
    moved = set()
    for a, b in zip(truths[:-1], truths[1:], strict=True):
        if {x.name for x in b.bodies} != names:
            raise ValueError("truths: expected the same object's bodies in every truth")
        for name in free - moved:
            X0 = np.asarray(a.body(name).X_WB, float)
            X1 = np.asarray(b.body(name).X_WB, float)
            shift = float(np.linalg.norm(X1[:3, 3] - X0[:3, 3]))
            R = X1[:3, :3] @ X0[:3, :3].T
            turn = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
            if shift > translation_m or turn > rotation_deg:
                moved.add(name)
    return free - moved


def ground_truth_errors(
    model: KinematicModel, body_names: dict[int, str], truth, *, unmoved=()
) -> dict:
    """The discovered model's errors against the true object (evaluation only).

    A true joint is *found* when a discovered joint joins the discovered bodies that are
    its two bodies (a static discovered body, the world root and bodies seen on no object
    pixel stand for "world" and for bodies fixed to it). The structure is correct when
    every true revolute, prismatic and disconnected joint is found with its type and no
    discovered revolute or prismatic joint joins bodies that no true joint joins.

    Args:
        model: the discovered model (world frame).
        body_names: discovered body id -> true body name (:func:`ground_truth_body_names`).
        truth: the ``ObjectGroundTruth`` at the start of the run.
        unmoved: names of free bases that no push moved (:func:`unmoved_free_bodies`):
            they count as fixed to the world, and their joint to the world is not asked
            for (the table and a base that never left it look the same). Their joints to
            the other bodies still are.

    Returns:
        The ``ground_truth`` entry of the report (``unmoved_free_bodies``: the sorted
        ``unmoved`` names).
    """
    unmoved = set(unmoved)
    # Bodies welded together in the truth (a rigid joint: a shelf's top on its bottom)
    # are one body to perception: each stands for its group, named by the group's first.
    group = nx.Graph()
    group.add_nodes_from(b.name for b in truth.bodies)
    group.add_edges_from((g.parent, g.child) for g in truth.joints if g.type == "rigid")
    canonical = {}
    for members in nx.connected_components(group):
        head = sorted(members)[0]
        canonical.update(dict.fromkeys(members, head))
    fixed_members = {b.name for b in truth.bodies if b.fixed_to_world} | unmoved
    fixed_heads = {canonical.get(m, m) for m in fixed_members}
    fixed = {n for n, head in canonical.items() if head in fixed_heads}

    def world_or(name: str) -> str:
        return "world" if name in fixed or name == "world" else canonical.get(name, name)

    def true_name(body_id: int) -> str:
        if body_id == -1:
            return "world"
        return world_or(body_names.get(int(body_id), "world"))

    static = {b.id for b in model.bodies if b.static}
    pairs = {}
    for j in model.joints:
        a = "world" if j.parent in static else true_name(j.parent)
        b = "world" if j.child in static else true_name(j.child)
        pairs.setdefault(frozenset((a, b)), []).append(j)
    entries = []
    correct = True
    for g in truth.joints:
        if g.type == "rigid":
            continue
        parent = world_or(g.parent)
        child = world_or(g.child)
        if parent == child == "world":
            continue  # an unmoved free base's joint to the table
        found = pairs.get(frozenset((parent, child)), [])
        j = found[0] if found else None
        entry = {
            "name": g.name,
            "type": g.type,
            "parent": g.parent,
            "child": g.child,
            "found": j is not None,
            "discovered_type": j.type if j is not None else None,
            "type_correct": bool(j is not None and j.type == g.type),
            "axis_error_deg": None,
            "point_error_m": None,
        }
        if j is not None and g.type in ("revolute", "prismatic") and j.type == g.type:
            entry["axis_error_deg"] = _angle_deg(j.axis, g.axis_W)
            if g.type == "revolute":
                entry["point_error_m"] = _line_distance(j.point, g.point_W, g.axis_W)
        correct &= entry["type_correct"]
        entries.append(entry)

    true_pairs = {
        frozenset((world_or(g.parent), world_or(g.child)))
        for g in truth.joints
        if g.type != "rigid"
    }
    for key, js in pairs.items():
        moving = any(j.type in ("revolute", "prismatic") for j in js)
        if moving and (len(key) == 1 or key not in true_pairs):
            correct = False  # a joint inside one true body, or between unjoined bodies
    return {
        "object": truth.name,
        "bodies": {str(k): v for k, v in sorted(body_names.items())},
        "joints": entries,
        "structure_correct": bool(correct),
        "unmoved_free_bodies": sorted(unmoved),
    }


def _check(cond: bool, where: str, what: str) -> None:
    if not cond:
        raise ValueError(f"report: {where}: {what}")


def _is_vec(v, n) -> bool:
    return (
        isinstance(v, list)
        and len(v) == n
        and all(isinstance(x, int | float) and math.isfinite(x) for x in v)
    )


def validate_report(report: Any) -> None:
    """Checks a report against the schema.

    Raises:
        ValueError: naming the first key that is missing or has the wrong type or value.
    """
    _check(isinstance(report, dict), "top level", f"expected an object, got {type(report)}")
    for key, types in _TOP.items():
        _check(key in report, key, "missing")
        value = report[key]
        ok = isinstance(value, types) and not (
            bool not in types and isinstance(value, bool) and int in types
        )
        _check(ok, key, f"expected {'/'.join(t.__name__ for t in types)}, got {value!r:.60}")
    _check(report["schema"] == REPORT_SCHEMA, "schema", f"expected {REPORT_SCHEMA!r}")
    _check(report["version"] == REPORT_VERSION, "version", f"expected {REPORT_VERSION}")
    _check(report["command"] in ("explore", "analyze"), "command", "expected explore/analyze")
    _check(report["mode"] in ("rgbd", "monocular"), "mode", "expected rgbd/monocular")
    _check(report["frame"] in ("world", "camera"), "frame", "expected world/camera")
    ids = set()
    for i, b in enumerate(report["bodies"]):
        where = f"bodies[{i}]"
        _check(isinstance(b, dict), where, "expected an object")
        for key in ("id", "static", "num_points", "centroid"):
            _check(key in b, f"{where}.{key}", "missing")
        _check(isinstance(b["id"], int) and not isinstance(b["id"], bool), where, "id: int")
        _check(isinstance(b["static"], bool), where, "static: expected a bool")
        _check(b["centroid"] is None or _is_vec(b["centroid"], 3), where, "centroid: [x,y,z]")
        ids.add(b["id"])
    for i, j in enumerate(report["joints"]):
        where = f"joints[{i}]"
        _check(isinstance(j, dict), where, "expected an object")
        for key in ("parent", "child", "type", "confidences", "axis", "point", "q_range"):
            _check(key in j, f"{where}.{key}", "missing")
        _check(j["type"] in JOINT_TYPES, f"{where}.type", f"expected one of {JOINT_TYPES}")
        for end in ("parent", "child"):
            _check(j[end] in ids | {-1}, f"{where}.{end}", f"body {j[end]} is not in bodies")
        conf = j["confidences"]
        _check(
            isinstance(conf, dict) and set(conf) == set(JOINT_TYPES),
            f"{where}.confidences",
            f"expected the keys {JOINT_TYPES}",
        )
        _check(
            all(isinstance(c, int | float) and 0 <= c <= 1 for c in conf.values()),
            f"{where}.confidences",
            "expected values in [0, 1]",
        )
        if j["type"] in ("revolute", "prismatic"):
            _check(_is_vec(j["axis"], 3), f"{where}.axis", "expected [x, y, z]")
        if j["type"] == "revolute":
            _check(_is_vec(j["point"], 3), f"{where}.point", "expected [x, y, z]")
        _check(
            _is_vec(j["q_range"], 2) and j["q_range"][0] <= j["q_range"][1],
            f"{where}.q_range",
            "expected [min, max]",
        )
    for i, f in enumerate(report["features"]):
        where = f"features[{i}]"
        _check(isinstance(f, dict), where, "expected an object")
        for key in ("interaction", "id", "body", "uv", "color"):
            _check(key in f, f"{where}.{key}", "missing")
        _check(f["body"] == -1 or f["body"] in ids or isinstance(f["body"], int), where, "body")
        _check(f["uv"] is None or _is_vec(f["uv"], 2), f"{where}.uv", "expected [u, v]")
    for i, r in enumerate(report["interactions"]):
        where = f"interactions[{i}]"
        _check(isinstance(r, dict), where, "expected an object")
        for key in ("index", "action", "phase", "num_features", "num_frames", "times_s"):
            _check(key in r, f"{where}.{key}", "missing")
    for k, v in report["stage_times_s"].items():
        _check(isinstance(v, int | float) and v >= 0, f"stage_times_s.{k}", "expected >= 0")
    gt = report["ground_truth"]
    if gt is not None:
        for key in ("bodies", "joints", "structure_correct"):
            _check(key in gt, f"ground_truth.{key}", "missing")


def write_report(path: str | os.PathLike, report: dict) -> Path:
    """Validates ``report`` and writes it as JSON atomically.

    Returns:
        The path written.

    Raises:
        ValueError: the report does not fit the schema (see :func:`validate_report`).
        OSError: the folder cannot be written.
    """
    validate_report(report)
    path = Path(path)
    text = json.dumps(report, indent=1, allow_nan=False)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".report-", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text + "\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def features_to_json(tracks, labels, interaction: int) -> list[dict]:
    """Every feature of one interaction's tracks as report entries.

    Args:
        tracks: the ``FeatureTracks``.
        labels: (N,) model body id per feature, -1 when discarded.
        interaction: the interaction index.
    """
    labels = np.asarray(labels, dtype=np.int64)
    out = []
    valid = tracks.valid
    first = np.argmax(valid, axis=1) if tracks.num_frames else np.zeros(0, int)
    for r in range(tracks.num_features):
        has = bool(valid[r].any())
        out.append(
            {
                "interaction": int(interaction),
                "id": int(tracks.ids[r]),
                "body": int(labels[r]),
                "uv": _vec(tracks.uv[r, first[r]]) if has else None,
                "color": [int(c) for c in tracks.colors[r, first[r] if has else 0]],
            }
        )
    return out


def build_report(
    *,
    command: str,
    mode: str,
    frame: str,
    object_name: str,
    model: KinematicModel,
    features: list[dict],
    interactions: list[dict],
    pushes_used: int,
    stop_reason: str,
    stage_times_s: dict[str, float],
    wall_time_s: float,
    ground_truth: dict | None = None,
    files: list[str] | None = None,
) -> dict:
    """Assembles a report dict (see the module docstring for every key).

    Raises:
        ValueError: the result does not fit the schema.
    """
    report = {
        "schema": REPORT_SCHEMA,
        "version": REPORT_VERSION,
        "command": command,
        "mode": mode,
        "frame": frame,
        "scale_known": bool(model.scale_known),
        "object": str(object_name),
        "model_ok": bool(model.ok),
        "message": str(model.message),
        "bodies": bodies_to_json(model),
        "features": features,
        "joints": joints_to_json(model),
        "interactions": interactions,
        "pushes_used": int(pushes_used),
        "stop_reason": str(stop_reason),
        "stage_times_s": {k: float(v) for k, v in stage_times_s.items()},
        "wall_time_s": float(wall_time_s),
        "ground_truth": ground_truth,
        "files": list(files or []),
    }
    validate_report(report)
    return report
