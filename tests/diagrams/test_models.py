"""Tests of the shipped models under ``diagrams/models/`` and of the no-download rule."""

import re
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

REPO = Path(__file__).resolve().parents[2]
MODELS = REPO / "diagrams" / "models"
PACKAGE_XML = MODELS / "package.xml"

ARM_URL = "package://ipm_models/iiwa14/iiwa14.sdf"
TABLE_URL = "package://ipm_models/table/table.sdf"
FLOOR_URL = "package://ipm_models/floor/floor.sdf"

# The published iiwa 14 R820 kinematics (m) and the pusher: fingertip sphere centre 0.065 m
# beyond the flange (sphere radius 0.015 m, so the tip reaches 0.08 m beyond the flange).
BASE_TO_J2, J2_TO_J4, J4_TO_J6, J6_TO_FLANGE, FLANGE_TO_TIP = 0.36, 0.42, 0.40, 0.126, 0.065


def _parser(plant: MultibodyPlant) -> Parser:
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(PACKAGE_XML))
    return parser


def _arm_plant() -> tuple[MultibodyPlant, object]:
    plant = MultibodyPlant(time_step=0.001)
    (arm,) = _parser(plant).AddModelsFromUrl(ARM_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", arm))
    plant.Finalize()
    return plant, arm


def test_package_xml_names_ipm_models():
    plant = MultibodyPlant(time_step=0.0)
    parser = _parser(plant)
    assert parser.package_map().Contains("ipm_models")
    assert Path(parser.package_map().GetPath("ipm_models")).resolve() == MODELS.resolve()


def test_arm_structure_limits_and_actuators():
    plant, arm = _arm_plant()
    assert plant.GetModelInstanceName(arm) == "iiwa14"
    assert plant.num_positions(arm) == 7
    assert plant.num_actuators(arm) == 7
    for i in range(8):
        plant.GetBodyByName(f"iiwa_link_{i}", arm)
    deg = np.deg2rad
    np.testing.assert_allclose(
        plant.GetPositionUpperLimits(), deg([170, 120, 170, 120, 170, 120, 175]), atol=1e-5
    )
    np.testing.assert_allclose(plant.GetPositionLowerLimits(), -plant.GetPositionUpperLimits())
    np.testing.assert_allclose(
        plant.GetVelocityUpperLimits(), deg([85, 85, 100, 75, 130, 135, 135]), atol=1e-5
    )
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), [320, 320, 176, 176, 110, 40, 40])
    for i in range(1, 8):
        joint = plant.GetJointByName(f"iiwa_joint_{i}", arm)
        assert joint.default_damping() > 0.0
    # Reflected rotor inertia keeps torque control of the light wrist joints stable at
    # millisecond steps (the wrist link alone has 0.001 kg m^2 about its axis).
    reflected = [
        plant.get_joint_actuator(i).default_reflected_inertia()
        for i in plant.GetJointActuatorIndices(arm)
    ]
    assert min(reflected) >= 0.05
    assert np.all(np.diff(reflected) <= 1e-9)  # proximal joints carry more
    context = plant.CreateDefaultContext()
    mass = plant.CalcTotalMass(context, [arm])
    assert 25.0 < mass < 40.0  # the iiwa 14 weighs about 30 kg


def test_pusher_tip_height_at_zero_configuration():
    plant, arm = _arm_plant()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm, np.zeros(7))
    p_WT = plant.GetFrameByName("pusher_tip", arm).CalcPoseInWorld(context).translation()
    expected = BASE_TO_J2 + J2_TO_J4 + J4_TO_J6 + J6_TO_FLANGE + FLANGE_TO_TIP
    np.testing.assert_allclose(p_WT, [0.0, 0.0, expected], atol=1e-9)


def test_joint_axes_alternate_z_and_y():
    """Moving joint 2 (a y axis) swings the tip in x; joint 1 (z axis) then turns it about z."""
    plant, arm = _arm_plant()
    context = plant.CreateDefaultContext()
    tip = plant.GetFrameByName("pusher_tip", arm)
    q = np.zeros(7)
    q[1] = np.pi / 2  # joint 2 about +y: the arm points along +x
    plant.SetPositions(context, arm, q)
    reach = J2_TO_J4 + J4_TO_J6 + J6_TO_FLANGE + FLANGE_TO_TIP
    np.testing.assert_allclose(
        tip.CalcPoseInWorld(context).translation(), [reach, 0, 0.36], atol=1e-9
    )
    q[0] = np.pi / 2  # joint 1 about +z: now along +y
    plant.SetPositions(context, arm, q)
    np.testing.assert_allclose(
        tip.CalcPoseInWorld(context).translation(), [0, reach, 0.36], atol=1e-9
    )
    q[:] = 0.0
    q[3] = np.pi / 2  # joint 4 about -y: the forearm points along -x
    plant.SetPositions(context, arm, q)
    np.testing.assert_allclose(
        tip.CalcPoseInWorld(context).translation(),
        [-(J4_TO_J6 + J6_TO_FLANGE + FLANGE_TO_TIP), 0, 0.78],
        atol=1e-9,
    )


def test_only_the_pusher_collides():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.001)
    (arm,) = _parser(plant).AddModelsFromUrl(ARM_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", arm))
    plant.Finalize()
    bodies = {}
    for body_index in plant.GetBodyIndices(arm):
        body = plant.get_body(body_index)
        n = len(plant.GetCollisionGeometriesForBody(body))
        bodies[body.name()] = n
    assert bodies.pop("iiwa_link_7") == 2  # rod and fingertip sphere
    assert all(n == 0 for n in bodies.values()), bodies
    inspector = scene_graph.model_inspector()
    tip_ids = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("iiwa_link_7", arm))
    radii = [inspector.GetShape(g).radius() for g in tip_ids if "tip" in inspector.GetName(g)]
    assert radii == [pytest.approx(0.015)]


def test_table_top_at_zero_and_floor_below_legs():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.001)
    parser = _parser(plant)
    (table,) = parser.AddModelsFromUrl(TABLE_URL)
    (floor,) = parser.AddModelsFromUrl(FLOOR_URL)
    assert plant.GetModelInstanceName(table) == "table"
    assert plant.GetModelInstanceName(floor) == "floor"
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName("table_link", table), RigidTransform()
    )
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName("floor_link", floor), RigidTransform()
    )
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()

    def nearest(p):
        results = query.ComputeSignedDistanceToPoint(np.asarray(p, float), threshold=10.0)
        best = min(results, key=lambda r: r.distance)
        return best.distance, plant.GetBodyFromFrameId(inspector.GetFrameId(best.id_G)).name()

    # Above the workspace centre and over the table's far corners: the top surface is z = 0.
    for xy in ([0.6, 0.0], [-0.28, 0.68], [1.08, -0.68]):
        d, name = nearest([*xy, 0.01])
        assert name == "table_link"
        assert d == pytest.approx(0.01, abs=1e-9)
    # Beyond the table's edge (x = 1.1) the top is not there.
    d, name = nearest([1.2, 0.0, 0.01])
    assert d == pytest.approx(np.hypot(0.1, 0.01), abs=1e-9)
    # Just above the floor, near a leg: the floor surface is z = -0.75.
    d, name = nearest([1.05, 0.65, -0.74])
    assert name == "floor_link"
    assert d == pytest.approx(0.01, abs=1e-9)
    assert isinstance(scene_graph, SceneGraph)


# ---------------------------------------------------------------------------------------------
# No download at run time.

_FORBIDDEN = [
    re.compile(p, re.IGNORECASE)
    for p in (
        r"drake_models",
        r"https?://",
        r"\burlopen\b",
        r"\burlretrieve\b",
        r"\burllib\.request\b",
        r"\brequests\.(get|post|Session)\b",
        r"\bhttpx\b",
        r"\bAddRemote\b",
        r"\bwget\b",
        r"\bcurl\s",
        r"\bhf_hub_download\b",
        r"\bgdown\b",
    )
]
# XML namespace declarations (xmlns:drake="...") are identifiers that no parser fetches.
_XMLNS = re.compile(r"""xmlns(:\w+)?\s*=\s*("[^"]*"|'[^']*')""")
_SKIP_DIRS = {".git", ".venv", "venv", "__pycache__", ".pytest_cache", ".ruff_cache", "build"}


def _walk(root: Path):
    for path in root.rglob("*"):
        rel = path.relative_to(REPO).parts
        if any(part in _SKIP_DIRS or part.endswith(".egg-info") for part in rel):
            continue
        if path.is_file():
            yield path


def files_to_check() -> list[Path]:
    """Every file under diagrams/models/, every *.yaml / *.yml, every *.py outside tests/."""
    files = set(_walk(MODELS))
    for path in _walk(REPO):
        rel = path.relative_to(REPO)
        if path.suffix in (".yaml", ".yml"):
            files.add(path)
        elif path.suffix == ".py" and rel.parts[0] != "tests":
            files.add(path)
    return sorted(files)


def offending_lines(text: str) -> list[str]:
    """Return the lines of ``text`` that would download something (namespace URIs excepted)."""
    bad = []
    for line in text.splitlines():
        stripped = _XMLNS.sub("", line)
        if any(p.search(stripped) for p in _FORBIDDEN):
            bad.append(line.strip())
    return bad


def test_offending_lines_detects_downloads():
    assert offending_lines('AddModelsFromUrl("package://drake_models/iiwa/x.sdf")')
    assert offending_lines("x = urllib.request.urlopen(u)")
    assert offending_lines("<uri>https://example.org/mesh.obj</uri>")
    assert offending_lines('<sdf xmlns:drake="http://drake.mit.edu"> <uri>http://a/b</uri>')
    assert not offending_lines('<sdf xmlns:drake="http://drake.mit.edu" version="1.9">')
    assert not offending_lines("package://ipm_models/iiwa14/iiwa14.sdf")


def test_nothing_downloads():
    files = files_to_check()
    assert PACKAGE_XML in files
    assert any(p.name == "station.py" or p.suffix == ".py" for p in files)
    offenders = {}
    for path in files:
        text = path.read_bytes().decode("utf-8", errors="replace")
        bad = offending_lines(text)
        if bad:
            offenders[str(path.relative_to(REPO))] = bad[:3]
    assert not offenders, "files that would download at run time: " + "; ".join(
        f"{k}: {v}" for k, v in offenders.items()
    )
