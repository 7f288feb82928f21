"""Target configurations for named joints, parsed from short strings.

A target string names one or more joints and the value each should reach, e.g.
``"door=90deg"``, ``"drawer = 10 cm"``, ``"joint_0_1=1.2rad, joint_1_2=-25mm"`` or, when
the model has exactly one movable joint, a bare ``"45deg"``. The grammar of one item is
``[JOINT=]VALUE[UNIT]``; items are separated by commas, semicolons or whitespace.

Units (case-insensitive):

* revolute joints: ``deg`` (also ``degree``/``degrees``/``°``) or ``rad`` (also
  ``radian``/``radians``); the value is returned in radians;
* prismatic joints: ``m``, ``cm`` or ``mm``; the value is returned in metres;
* no unit: the value is already in SI units of the joint type (radians or metres).

A unit that does not fit the joint type (``"drawer=30deg"`` on a prismatic joint) is an
error, as are unknown joints (the message lists the joints the model has), repeated joints,
unknown units and text that is not a number. Pure Python: no pydrake here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping

__all__ = ["JOINT_UNITS", "check_target_syntax", "format_target", "parse_target"]

#: Unit name -> (joint type, factor to SI).
JOINT_UNITS: dict[str, tuple[str, float]] = {
    "deg": ("revolute", math.pi / 180.0),
    "degree": ("revolute", math.pi / 180.0),
    "degrees": ("revolute", math.pi / 180.0),
    "°": ("revolute", math.pi / 180.0),
    "rad": ("revolute", 1.0),
    "radian": ("revolute", 1.0),
    "radians": ("revolute", 1.0),
    "m": ("prismatic", 1.0),
    "cm": ("prismatic", 0.01),
    "mm": ("prismatic", 0.001),
}

_ITEM = re.compile(
    r"""^\s*
    (?:(?P<name>[A-Za-z_][\w.:/-]*)\s*=\s*)?      # optional JOINT=
    (?P<value>[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)   # VALUE
    \s*(?P<unit>[^\s\d.+-][^\s]*)?                 # optional UNIT
    \s*$""",
    re.VERBOSE,
)

_JOINT_TYPES = ("revolute", "prismatic")


def _joint_types(joints) -> dict[str, str | None]:
    """Normalizes ``joints`` into name -> type (None when the type is not known)."""
    if isinstance(joints, str):
        raise ValueError(
            f"joint_names: expected a collection of joint names or a mapping name -> type, "
            f"got the string {joints!r}"
        )
    if isinstance(joints, Mapping):
        out = {}
        for name, kind in joints.items():
            if kind is not None and kind not in _JOINT_TYPES:
                raise ValueError(
                    f"joint_names: joint {name!r} has type {kind!r}; expected one of "
                    f"{_JOINT_TYPES} or None"
                )
            out[str(name)] = kind
        return out
    if not isinstance(joints, Iterable):
        raise ValueError(f"joint_names: expected joint names, got {joints!r}")
    return {str(name): None for name in joints}


def _split_items(text: str) -> list[str]:
    # Join "name = value unit" written with spaces, then split on separators.
    compact = re.sub(r"\s*=\s*", "=", text.strip())
    compact = re.sub(r"(?<=[\d.])\s+(?=[^\s\d.,;=+-][^\s,;=]*(?:[\s,;]|$))", "", compact)
    return [item for item in re.split(r"[,;\s]+", compact) if item]


def parse_target(text: str, joint_names) -> dict[str, float]:
    """Parses a target configuration string into joint values in SI units.

    Args:
        text: one or more items ``[JOINT=]VALUE[UNIT]`` separated by commas, semicolons or
            whitespace (see the module docstring for the units).
        joint_names: the joints of the model: a mapping name -> type ("revolute" or
            "prismatic"; None if unknown) or a collection of names (types unknown: any
            unit is accepted and converted, but a revolute and a prismatic unit cannot be
            checked against the joint).

    Returns:
        Joint name -> target value, radians for revolute and metres for prismatic joints,
        in the order the items were given.

    Raises:
        ValueError: an empty or unparseable text (the text and the expected form are in
            the message); a bare value when the model does not have exactly one joint; a
            joint the model does not have (the message lists the joints it has); a joint
            named twice; an unknown unit; a unit that does not fit the joint type; a value
            that is not finite.
    """
    types = _joint_types(joint_names)
    if not isinstance(text, str):
        raise ValueError(f"text: expected a string like 'joint=90deg', got {text!r}")
    items = _split_items(text)
    if not items:
        raise ValueError(
            f"text: expected at least one target like 'joint=90deg' or '10cm', got {text!r}"
        )
    names = list(types)
    out: dict[str, float] = {}
    for item in items:
        m = _ITEM.match(item)
        if m is None:
            raise ValueError(
                f"text: cannot parse {item!r} in {text!r}; expected [JOINT=]VALUE[UNIT] with "
                f"UNIT one of deg, rad, m, cm, mm (joints: {names})"
            )
        name = m.group("name")
        if name is None:
            if len(names) != 1:
                raise ValueError(
                    f"text: {item!r} gives no joint name, which is only allowed when the model "
                    f"has exactly one joint; it has {len(names)}: {names}"
                )
            name = names[0]
        if name not in types:
            raise ValueError(f"text: the model has no joint {name!r}; its joints are {names}")
        if name in out:
            raise ValueError(f"text: joint {name!r} is given more than once in {text!r}")
        value = float(m.group("value"))
        if not math.isfinite(value):
            raise ValueError(f"text: the value of {name!r} in {text!r} is not finite")
        unit = m.group("unit")
        kind = types[name]
        if unit is not None:
            key = unit.lower()
            if key not in JOINT_UNITS:
                raise ValueError(
                    f"text: unknown unit {unit!r} in {item!r}; expected one of deg, rad "
                    "(revolute) or m, cm, mm (prismatic)"
                )
            unit_kind, factor = JOINT_UNITS[key]
            if kind is not None and unit_kind != kind:
                allowed = "deg or rad" if kind == "revolute" else "m, cm or mm"
                raise ValueError(
                    f"text: unit {unit!r} in {item!r} is for {unit_kind} joints, but "
                    f"{name!r} is {kind}; expected {allowed}"
                )
            value *= factor
        out[name] = value
    return out


def check_target_syntax(text: str) -> list[tuple[str | None, float, str | None]]:
    """Checks a target string's form and units without a model (before any simulation).

    Args:
        text: one or more items ``[JOINT=]VALUE[UNIT]`` (see :func:`parse_target`).

    Returns:
        The items as ``(joint name or None, value as written, unit or None)``.

    Raises:
        ValueError: an empty or unparseable text, an unknown unit, or a value that is not
            finite (the message gives the item and the expected form).
    """
    if not isinstance(text, str):
        raise ValueError(f"text: expected a string like 'joint=90deg', got {text!r}")
    items = _split_items(text)
    if not items:
        raise ValueError(
            f"text: expected at least one target like 'joint=90deg' or '10cm', got {text!r}"
        )
    out = []
    for item in items:
        m = _ITEM.match(item)
        if m is None:
            raise ValueError(
                f"text: cannot parse {item!r} in {text!r}; expected [JOINT=]VALUE[UNIT] with "
                "UNIT one of deg, rad, m, cm, mm"
            )
        value = float(m.group("value"))
        if not math.isfinite(value):
            raise ValueError(f"text: the value in {item!r} is not finite")
        unit = m.group("unit")
        if unit is not None and unit.lower() not in JOINT_UNITS:
            raise ValueError(
                f"text: unknown unit {unit!r} in {item!r}; expected one of deg, rad "
                "(revolute) or m, cm, mm (prismatic)"
            )
        out.append((m.group("name"), value, unit))
    return out


def format_target(value: float, joint_type: str) -> str:
    """A human-readable joint value: degrees for revolute, millimetres for prismatic.

    Args:
        value: radians (revolute) or metres (prismatic).
        joint_type: "revolute" or "prismatic".

    Raises:
        ValueError: an unknown joint type.
    """
    if joint_type == "revolute":
        return f"{math.degrees(value):.2f} deg"
    if joint_type == "prismatic":
        return f"{value * 1000.0:.1f} mm"
    raise ValueError(f"joint_type: expected 'revolute' or 'prismatic', got {joint_type!r}")
