"""Pictures of the interactive-perception diagrams (Graphviz), for the documentation.

Writes ``world.dot`` / ``analysis.dot`` (``Diagram.GetGraphvizString``) of the two
diagrams of :mod:`diagrams.interactive_perception` - the simulated world (station,
feature tracker, push controller) and the analysis chain (segmenter, shape and motion,
kinematic structure, model builder, planner slot) - and ``diagram.dot``, both in one
picture with the interaction loop's hand-overs drawn as dashed edges (the tracks fixed
on the analysis diagram once per push, the body motions relabelled by
``match_bodies``, the links' world points, the next push command); and
``manipulation.dot``, the one-diagram manipulation loop of
:mod:`diagrams.manipulation_diagram` (station, tracker, controller, configuration
estimator, clearance cloud, target-configuration planner). Each is rendered to
SVG with Graphviz's ``dot`` when it is installed (``apt-get install graphviz``).
Nothing else needs it: tests and CI never call ``dot``.

Regenerate the committed pictures with::

    .venv/bin/python -m diagrams.picture --out docs

(``docs/diagram.dot|svg``, ``docs/world.dot|svg``, ``docs/analysis.dot|svg``,
``docs/manipulation.dot|svg``).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
from pathlib import Path

__all__ = ["combined_dot", "diagram_dot_strings", "main", "render_svg"]


def diagram_dot_strings(*, max_depth: int = 1) -> dict[str, str]:
    """The Graphviz sources of the world and analysis diagrams.

    Args:
        max_depth: how many levels of nested diagrams to expand (1: the station is one
            box with its exported ports).

    Returns:
        {"world": dot text, "analysis": dot text}.

    Raises:
        ValueError: a negative ``max_depth``.
    """
    if int(max_depth) < 0:
        raise ValueError(f"max_depth: expected >= 0, got {max_depth}")
    from diagrams.interactive_perception import build_interactive_perception
    from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario

    # A small camera: the picture shows the wiring, not the images.
    scenario = Scenario(
        objects=[ObjectPlacement(name="scissors")], camera=CameraConfig(width=64, height=48)
    )
    ip = build_interactive_perception(scenario)
    world = ip.world.GetGraphvizString(max_depth=int(max_depth))
    analysis = ip.analysis.diagram.GetGraphvizString(max_depth=int(max_depth))
    w_in = {n: ip.world.GetInputPort(n).get_index() for n in ("command",)}
    w_out = {n: ip.world.GetOutputPort(n).get_index() for n in ("tracks",)}
    a = ip.analysis.diagram
    a_in = {n: a.GetInputPort(n).get_index() for n in ("tracks", "body_motions", "link_points_W")}
    a_out = {n: a.GetOutputPort(n).get_index() for n in ("body_motions", "command")}
    loop = [
        (("world", "out", w_out["tracks"]), ("analysis", "in", a_in["tracks"]), "once per push"),
        (
            ("analysis", "out", a_out["body_motions"]),
            ("analysis", "in", a_in["body_motions"]),
            "match_bodies",
        ),
        (
            ("world", "out", w_out["tracks"]),
            ("analysis", "in", a_in["link_points_W"]),
            "depth -> world",
        ),
        (("analysis", "out", a_out["command"]), ("world", "in", w_in["command"]), "next push"),
    ]
    return {
        "world": world,
        "analysis": analysis,
        "diagram": combined_dot({"world": world, "analysis": analysis}, loop),
        "manipulation": _manipulation_dot(scenario, int(max_depth)),
    }


def _manipulation_dot(scenario, max_depth: int) -> str:
    """The one-diagram manipulation loop (:mod:`diagrams.manipulation_diagram`), with the
    scissors' catalog model standing in for a discovered one."""
    import tempfile

    from diagrams.manipulate import load_target_model
    from diagrams.manipulation_diagram import build_manipulation_diagram
    from diagrams.objects import get_object

    (_, text), *_ = get_object("scissors").model_texts()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scissors.sdf"
        path.write_text(text)
        model = load_target_model(path)
    md = build_manipulation_diagram(scenario, model, "scissors_pivot=-10deg")
    return md.diagram.GetGraphvizString(max_depth=max_depth)


def _body_and_id(dot: str) -> tuple[str, str]:
    """The statements inside a ``digraph _ID { ... }`` and its ID."""
    m = re.match(r"\s*digraph\s+_(\d+)\s*\{(.*)\}\s*$", dot, re.DOTALL)
    if m is None:
        raise ValueError("dot: expected a Drake 'digraph _ID { ... }' Graphviz string")
    return m.group(2), m.group(1)


def combined_dot(parts: dict[str, str], loop) -> str:
    """One Graphviz graph of several Drake diagrams plus dashed hand-over edges.

    Args:
        parts: name -> ``GetGraphvizString()`` of a diagram.
        loop: ``((name, "out"|"in", port index), (name, "out"|"in", port index), label)``
            edges from an exported port of one diagram to an exported port of another.

    Returns:
        The dot text.

    Raises:
        ValueError: a part that is not a Drake diagram's Graphviz string, or an edge
            naming an unknown part or side.
    """
    bodies, ids = [], {}
    for name, dot in parts.items():
        body, ident = _body_and_id(dot)
        bodies.append(body)
        ids[name] = ident
    edges = []
    for (pa, sa, ia), (pb, sb, ib), label in loop:
        for part, side in ((pa, sa), (pb, sb)):
            if part not in ids or side not in ("in", "out"):
                raise ValueError(f"loop: unknown port {(part, side)!r}")
        edges.append(
            f"s{ids[pa]}{sa}:{int(ia)}:e -> s{ids[pb]}{sb}:{int(ib)}:w "
            f'[style=dashed, color=gray40, fontcolor=gray40, label="{label}", constraint=false];'
        )
    return "digraph ipm {\nrankdir=LR\n" + "\n".join(bodies + edges) + "\n}\n"


def render_svg(dot_path: Path, svg_path: Path) -> bool:
    """Renders ``dot_path`` to ``svg_path`` with Graphviz ``dot``.

    Returns:
        True when rendered, False when ``dot`` is not installed.

    Raises:
        subprocess.CalledProcessError: ``dot`` failed on the file.
    """
    dot = shutil.which("dot")
    if dot is None:
        return False
    subprocess.run([dot, "-Tsvg", str(dot_path), "-o", str(svg_path)], check=True, timeout=120)
    return True


def main(argv=None) -> int:
    """Writes the .dot files (and SVGs when ``dot`` exists) into ``--out``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs", help="output folder (default docs)")
    parser.add_argument("--max-depth", type=int, default=1, help="nested levels to expand")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, text in diagram_dot_strings(max_depth=args.max_depth).items():
        dot_path = out / f"{name}.dot"
        dot_path.write_text(text)
        svg = out / f"{name}.svg"
        done = render_svg(dot_path, svg)
        print(f"{dot_path}" + (f", {svg}" if done else " (dot not installed: no SVG)"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
