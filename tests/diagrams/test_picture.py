"""The diagram picture: combining Drake Graphviz strings, and the committed docs picture."""

from pathlib import Path

import pytest

from diagrams.picture import combined_dot

DOCS = Path(__file__).resolve().parents[2] / "docs"

A = "digraph _7 {\nrankdir=LR\nsubgraph cluster7diagram {\ns7in [shape=none];\n}\n}\n"
B = "digraph _12 {\nrankdir=LR\nsubgraph cluster12diagram {\ns12out [shape=none];\n}\n}\n"


def test_combined_dot_keeps_both_bodies_and_draws_the_loop_edges():
    text = combined_dot({"a": A, "b": B}, [(("b", "out", 3), ("a", "in", 1), "next push")])
    assert text.startswith("digraph ipm {") and text.rstrip().endswith("}")
    assert "subgraph cluster7diagram" in text and "subgraph cluster12diagram" in text
    assert text.count("digraph") == 1  # the parts' own headers are gone
    assert "s12out:3:e -> s7in:1:w [style=dashed" in text and 'label="next push"' in text
    assert text.count("{") == text.count("}")


def test_combined_dot_rejects_bad_parts_and_ports():
    with pytest.raises(ValueError, match="dot: expected"):
        combined_dot({"a": "graph x {}"}, [])
    with pytest.raises(ValueError, match="loop: unknown port"):
        combined_dot({"a": A}, [(("a", "in", 0), ("z", "in", 0), "x")])
    with pytest.raises(ValueError, match="loop: unknown port"):
        combined_dot({"a": A}, [(("a", "sideways", 0), ("a", "in", 0), "x")])


@pytest.mark.parametrize(
    ("picture", "systems"),
    [
        (
            "diagram",
            (
                "station",
                "feature_tracker",
                "push_controller",
                "rigid_body_segmenter",
                "shape_motion_estimator",
                "kinematic_structure_estimator",
                "object_model_builder",
                "planner",
            ),
        ),
        (
            "manipulation",
            (
                "station",
                "feature_tracker",
                "push_controller",
                "configuration_estimator",
                "clearance_cloud",
                "target_configuration_planner",
            ),
        ),
    ],
)
def test_committed_picture_shows_every_system(picture, systems):
    dot = (DOCS / f"{picture}.dot").read_text()
    for name in systems:
        assert f"name={name}" in dot, name
    assert (DOCS / f"{picture}.svg").read_text().lstrip().startswith("<?xml")
