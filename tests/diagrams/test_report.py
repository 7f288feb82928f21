"""Tests of the report.json schema, writer and ground-truth errors (diagrams.report)."""

import copy
import json
from types import SimpleNamespace

import numpy as np
import pytest

from diagrams.objects.ground_truth import BodyGroundTruth, JointGroundTruth, ObjectGroundTruth
from diagrams.report import (
    REPORT_VERSION,
    build_report,
    confidence_table,
    features_to_json,
    ground_truth_body_names,
    ground_truth_errors,
    unmoved_free_bodies,
    validate_report,
    write_report,
)
from perception.evidence import DiscoveredBody, DiscoveredJoint, FeatureTracks, KinematicModel


def _model(axis=(0.0, 0.0, 1.0), point=(0.45, 0.0, 0.2), joint_type="revolute", static=True):
    rng = np.random.default_rng(0)
    frame = DiscoveredBody(
        id=0, points=rng.random((10, 3)), feature_ids=np.arange(10), static=static
    )
    door = DiscoveredBody(id=3, points=rng.random((8, 3)), feature_ids=np.arange(10, 18))
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    conf = {"revolute": [0.05, 0.05, 0.85, 0.05], "prismatic": [0.05, 0.85, 0.05, 0.05]}
    joint = DiscoveredJoint(
        parent=0,
        child=3,
        type=joint_type,
        confidences=conf[joint_type],
        axis=axis,
        point=point,
        q_range=[0.0, 0.4],
    )
    return KinematicModel(bodies=(frame, door), joints=(joint,), root=0, frame="world")


def _tracks(n=4, t=3):
    uv = np.tile(np.array([[10.0, 20.0]]), (n, t, 1))
    uv[:, :, 0] += np.arange(n)[:, None] * 10
    return FeatureTracks(
        ids=np.arange(n) + 100,
        uv=uv,
        valid=np.ones((n, t), bool),
        colors=np.full((n, 3), 7, np.uint8),
        t=np.arange(t) * 0.1,
        K=np.diag([100.0, 100.0, 1.0]),
        image_size=(64, 48),
    )


def _report(model=None):
    model = model or _model()
    tracks = _tracks()
    return build_report(
        command="explore",
        mode="rgbd",
        frame="world",
        object_name="door",
        model=model,
        features=features_to_json(tracks, np.array([0, 3, -1, 3]), 0),
        interactions=[
            {
                "index": 0,
                "action": "push_major",
                "link": 0,
                "phase": "done",
                "status": "",
                "num_features": 4,
                "num_frames": 3,
                "times_s": {},
            }
        ],
        pushes_used=1,
        stop_reason="budget",
        stage_times_s={"analysis": 0.5},
        wall_time_s=2.0,
        ground_truth=None,
        files=["model.sdf"],
    )


def test_built_report_validates_and_round_trips(tmp_path):
    report = _report()
    assert report["version"] == REPORT_VERSION and report["schema"] == "ipm.report"
    path = write_report(tmp_path / "report.json", report)
    back = json.loads(path.read_text())
    validate_report(back)
    assert back == report
    (joint,) = back["joints"]
    assert joint["type"] == "revolute" and joint["confidences"]["revolute"] == 0.85
    assert np.allclose(joint["axis"], [0, 0, 1]) and joint["q_range"] == [0.0, 0.4]
    assert [f["body"] for f in back["features"]] == [0, 3, -1, 3]
    assert back["features"][1] == {
        "interaction": 0,
        "id": 101,
        "body": 3,
        "uv": [20.0, 20.0],
        "color": [7, 7, 7],
    }
    assert not [p for p in tmp_path.iterdir() if p.name != "report.json"]  # no temp file


@pytest.mark.parametrize(
    ("edit", "where"),
    [
        (lambda r: r.pop("joints"), "joints"),
        (lambda r: r.update(version=2), "version"),
        (lambda r: r.update(schema="other"), "schema"),
        (lambda r: r.update(pushes_used=True), "pushes_used"),
        (lambda r: r.update(frame="map"), "frame"),
        (lambda r: r["joints"][0].update(parent=9), "joints[0].parent"),
        (lambda r: r["joints"][0]["confidences"].update(rigid=1.5), "joints[0].confidences"),
        (lambda r: r["joints"][0].update(axis=None), "joints[0].axis"),
        (lambda r: r["joints"][0].update(q_range=[1.0, 0.0]), "joints[0].q_range"),
        (lambda r: r["features"][0].pop("body"), "features[0].body"),
        (lambda r: r["stage_times_s"].update(analysis=-1.0), "stage_times_s.analysis"),
    ],
)
def test_validator_names_what_is_wrong(tmp_path, edit, where):
    report = copy.deepcopy(_report())
    edit(report)
    with pytest.raises(ValueError, match=rf"report: {__import__('re').escape(where)}"):
        validate_report(report)
    with pytest.raises(ValueError):
        write_report(tmp_path / "report.json", report)
    assert not list(tmp_path.iterdir())  # nothing written, nothing partial


def test_confidence_table_lists_each_joined_pair():
    table = confidence_table(_model())
    lines = table.splitlines()
    assert "revolute" in lines[0] and "disconnected" in lines[0]
    assert lines[2].split() == ["0", "3", "0.05", "0.05", "0.85", "0.05", "revolute"]
    empty = KinematicModel(bodies=(), joints=(), ok=False, message="nothing moved")
    assert "nothing moved" in confidence_table(empty)


def _truth():
    eye = np.eye(4)
    return ObjectGroundTruth(
        name="door",
        bodies=(
            BodyGroundTruth(
                name="frame", model="door", body_index=5, X_WB=eye, fixed_to_world=True
            ),
            BodyGroundTruth(
                name="leaf", model="door", body_index=6, X_WB=eye, fixed_to_world=False
            ),
        ),
        joints=(
            JointGroundTruth(
                name="hinge",
                type="revolute",
                drake_type="revolute",
                parent="frame",
                child="leaf",
                axis_W=[0, 0, 1],
                point_W=[0.45, 0.0, 0.0],
                lower=0.0,
                upper=1.5,
                q=0.0,
            ),
        ),
    )


def test_ground_truth_errors_measure_axis_and_point():
    tilt = np.radians(3.0)
    model = _model(axis=(np.sin(tilt), 0.0, np.cos(tilt)), point=(0.46, 0.0, 0.3))
    gt = ground_truth_errors(model, {0: "frame", 3: "leaf"}, _truth())
    (hinge,) = gt["joints"]
    assert hinge["found"] and hinge["type_correct"]
    assert hinge["axis_error_deg"] == pytest.approx(3.0, abs=1e-6)
    assert hinge["point_error_m"] == pytest.approx(0.01, abs=1e-9)
    assert gt["structure_correct"]
    wrong = ground_truth_errors(_model(joint_type="prismatic"), {0: "frame", 3: "leaf"}, _truth())
    assert wrong["joints"][0]["discovered_type"] == "prismatic"
    assert not wrong["joints"][0]["type_correct"] and not wrong["structure_correct"]
    # The joint found between two pieces of the same true body is over-segmentation.
    split = ground_truth_errors(_model(static=False), {0: "leaf", 3: "leaf"}, _truth())
    assert not split["structure_correct"] and not split["joints"][0]["found"]
    report = _report()
    report["ground_truth"] = gt
    validate_report(report)


def _free_truth(base_pose=None):
    """A laptop-like object loose on the table: base free, lid hinged to it."""
    eye = np.eye(4)
    return ObjectGroundTruth(
        name="laptop",
        bodies=(
            BodyGroundTruth(
                name="base",
                model="laptop",
                body_index=5,
                X_WB=eye if base_pose is None else base_pose,
                fixed_to_world=False,
            ),
            BodyGroundTruth(
                name="lid", model="laptop", body_index=6, X_WB=eye, fixed_to_world=False
            ),
        ),
        joints=(
            JointGroundTruth(
                name="base",
                type="disconnected",
                drake_type="quaternion_floating",
                parent="world",
                child="base",
                axis_W=[np.nan] * 3,
                point_W=[np.nan] * 3,
                lower=-np.inf,
                upper=np.inf,
                q=np.nan,
            ),
            JointGroundTruth(
                name="hinge",
                type="revolute",
                drake_type="revolute",
                parent="base",
                child="lid",
                axis_W=[0, 0, 1],
                point_W=[0.45, 0.0, 0.0],
                lower=0.0,
                upper=1.5,
                q=0.0,
            ),
        ),
    )


def test_a_free_base_no_push_moved_counts_as_fixed_to_the_world():
    still = [_free_truth(), _free_truth()]
    assert unmoved_free_bodies(still) == {"base"}
    slid = np.eye(4)
    slid[0, 3] = 0.03
    assert unmoved_free_bodies([_free_truth(), _free_truth(slid), _free_truth(slid)]) == set()
    turned = np.eye(4)
    turned[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    assert unmoved_free_bodies([_free_truth(), _free_truth(turned)]) == set()
    nudged = np.eye(4)
    nudged[0, 3] = 0.004  # under the 1 cm threshold
    assert unmoved_free_bodies([_free_truth(), _free_truth(nudged)]) == {"base"}
    with pytest.raises(ValueError, match="truths"):
        unmoved_free_bodies([])
    # The lid hinged to a static body that is the (never moved) base: right.
    model = _model()
    names = {0: "base", 3: "lid"}
    gt = ground_truth_errors(model, names, _free_truth(), unmoved={"base"})
    assert gt["structure_correct"] and gt["unmoved_free_bodies"] == ["base"]
    assert [j["name"] for j in gt["joints"]] == ["hinge"]
    # Once the base moved, its freedom from the table must be found too.
    moved = ground_truth_errors(model, names, _free_truth())
    assert not moved["structure_correct"]
    assert {j["name"]: j["found"] for j in moved["joints"]} == {"base": False, "hinge": False}
    # An unmoved base excuses nothing else: the hinge is still asked for, with its type.
    other = ground_truth_errors(
        _model(joint_type="prismatic"), names, _free_truth(), unmoved={"base"}
    )
    assert not other["structure_correct"]
    empty = KinematicModel(bodies=model.bodies, joints=(), root=0, frame="world")
    assert not ground_truth_errors(empty, names, _free_truth(), unmoved={"base"})[
        "structure_correct"
    ]


def test_ground_truth_body_names_vote_by_label_image():
    tracks = _tracks()  # features at u = 10, 20, 30, 40; v = 20
    image = np.zeros((48, 64), np.int64)
    image[:, :25] = 6  # leaf
    image[:, 25:] = 5  # frame
    record = SimpleNamespace(first_label_image=image, tracks=tracks, labels=np.array([3, 3, 0, 0]))
    assert ground_truth_body_names([record], _truth()) == {3: "leaf", 0: "frame"}


def test_bodies_welded_in_the_truth_are_one_body_to_the_score():
    """A shelf's top is welded to its bottom: features on the top name the bottom's joint."""
    import dataclasses

    truth = _free_truth()
    cover = BodyGroundTruth(
        name="cover", model="laptop", body_index=7, X_WB=np.eye(4), fixed_to_world=False
    )
    weld = dataclasses.replace(
        truth.joints[1], name="weld", type="rigid", drake_type="weld", parent="lid", child="cover"
    )
    welded = dataclasses.replace(truth, bodies=(*truth.bodies, cover), joints=(*truth.joints, weld))
    # The discovered lid's features all lie on the cover: the hinge is still found.
    model = _model()
    gt = ground_truth_errors(model, {0: "base", 3: "cover"}, welded, unmoved={"base"})
    assert gt["structure_correct"]
    assert {j["name"]: j["found"] for j in gt["joints"]} == {"hinge": True}
    # Without the weld the cover is a body of its own and the hinge is not found.
    plain = dataclasses.replace(welded, joints=truth.joints)
    assert not ground_truth_errors(model, {0: "base", 3: "cover"}, plain, unmoved={"base"})[
        "structure_correct"
    ]
    # A revolute joint between two welded pieces is a joint inside one true body: wrong.
    inside = ground_truth_errors(
        _model(static=False), {0: "lid", 3: "cover"}, welded, unmoved={"base"}
    )
    assert not inside["structure_correct"]
