"""Tests of target-string parsing (planning/targets.py)."""

import math

import pytest

from planning.targets import format_target, parse_target

JOINTS = {"door": "revolute", "drawer": "prismatic"}


@pytest.mark.parametrize(
    "text, expected",
    [
        ("door=90deg", {"door": math.pi / 2}),
        ("door = 1.5 rad", {"door": 1.5}),
        ("drawer=10cm", {"drawer": 0.1}),
        ("drawer = 25 mm", {"drawer": 0.025}),
        ("drawer=-0.2m", {"drawer": -0.2}),
        ("door=45degrees, drawer=1e2mm", {"door": math.pi / 4, "drawer": 0.1}),
        ("door=0.5; drawer=0.03", {"door": 0.5, "drawer": 0.03}),
        ("door=30° drawer=3cm", {"door": math.pi / 6, "drawer": 0.03}),
        ("door=1deg", {"door": math.radians(1)}),
        ("door=10DEG", {"door": math.radians(10)}),
    ],
)
def test_parses_values_to_si(text, expected):
    got = parse_target(text, JOINTS)
    assert list(got) == list(expected)
    for name, value in expected.items():
        assert got[name] == pytest.approx(value, rel=1e-12, abs=1e-15)


def test_bare_value_only_with_one_joint():
    assert parse_target("-20deg", {"hinge": "revolute"}) == {"hinge": pytest.approx(-math.pi / 9)}
    assert parse_target("7.5 cm", ["slider"]) == {"slider": pytest.approx(0.075)}
    with pytest.raises(ValueError, match=r"exactly one joint.*\['door', 'drawer'\]"):
        parse_target("45deg", JOINTS)


def test_unknown_joint_lists_the_joints():
    with pytest.raises(ValueError, match=r"no joint 'lid'.*\['door', 'drawer'\]"):
        parse_target("lid=30deg", JOINTS)


def test_unit_must_fit_the_joint_type():
    with pytest.raises(ValueError, match=r"'cm'.*prismatic.*'door' is revolute.*deg or rad"):
        parse_target("door=3cm", JOINTS)
    with pytest.raises(ValueError, match=r"'deg'.*revolute.*'drawer' is prismatic.*m, cm or mm"):
        parse_target("drawer=30deg", JOINTS)


@pytest.mark.parametrize("text", ["door=3parsecs", "door=5 inch", "door=2kg"])
def test_unknown_units(text):
    with pytest.raises(ValueError, match="unknown unit"):
        parse_target(text, JOINTS)


@pytest.mark.parametrize("text", ["door=abc", "door=", "=5deg", "door==3", "door=1.2.3deg"])
def test_unparseable_text(text):
    with pytest.raises(ValueError, match=r"text:"):
        parse_target(text, JOINTS)


def test_empty_repeated_and_bad_arguments():
    with pytest.raises(ValueError, match="at least one target"):
        parse_target("  ", JOINTS)
    with pytest.raises(ValueError, match="more than once"):
        parse_target("door=1deg door=2deg", JOINTS)
    with pytest.raises(ValueError, match="joint_names"):
        parse_target("door=1deg", "door")
    with pytest.raises(ValueError, match="joint_names.*type"):
        parse_target("door=1deg", {"door": "ball"})
    with pytest.raises(ValueError, match="text: expected a string"):
        parse_target(3.0, JOINTS)


def test_format_target():
    assert format_target(math.pi / 2, "revolute") == "90.00 deg"
    assert format_target(0.1, "prismatic") == "100.0 mm"
    with pytest.raises(ValueError, match="joint_type"):
        format_target(1.0, "ball")


def test_check_target_syntax_without_a_model():
    from planning.targets import check_target_syntax

    assert check_target_syntax("door=90deg, 10 cm") == [("door", 90.0, "deg"), (None, 10.0, "cm")]
    with pytest.raises(ValueError, match="unknown unit 'furlongs'"):
        check_target_syntax("3furlongs")
    with pytest.raises(ValueError, match="cannot parse"):
        check_target_syntax("door=abc")
    with pytest.raises(ValueError, match="at least one target"):
        check_target_syntax("  ")
