"""Tests of the `ipm demo` subcommand and its helpers (short runs, small images)."""

import argparse

import numpy as np
import pytest

from diagrams import demo
from diagrams.scenario import CameraConfig, ObjectPlacement, Scenario


def _args(tmp_path, *extra):
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    return parser.parse_args(
        ["--out", str(tmp_path / "out"), "--width", "64", "--height", "48", *extra]
    )


def test_bad_options_raise(tmp_path):
    with pytest.raises(ValueError, match="--actions"):
        demo.run(_args(tmp_path, "--actions", "poke"))
    with pytest.raises(ValueError, match="--max-force"):
        demo.run(_args(tmp_path, "--max-force", "-3"))
    with pytest.raises(ValueError, match="--pushes"):
        demo.run(_args(tmp_path, "--pushes", "0"))


def test_link_points_follow_the_geometry():
    pd = demo.build_push_diagram(
        Scenario(
            objects=[ObjectPlacement(name="scissors")], camera=CameraConfig(width=32, height=24)
        )
    )
    obj, instances = pd.station.objects["scissors"]
    truth = obj.ground_truth(pd.station.plant, pd.plant_context, instances)
    body = truth.movable_bodies()[0]
    points = demo.link_points_W(pd.station, pd.plant_context, body.name)
    assert points.shape[1] == 3 and len(points) > 50
    # The points surround the body: their centre is near the body's geometry, on the table.
    assert np.all(points[:, 2] > -1e-6) and np.all(points[:, 2] < 0.1)
    assert np.linalg.norm(points.mean(axis=0)[:2] - body.X_WB[:2, 3]) < 0.2
    with pytest.raises(ValueError, match="body_name"):
        demo.link_points_W(pd.station, pd.plant_context, "no_such_body")
    # The whole object's points: every body's, each of them near its own.
    cloud = demo.object_points_W(pd.station, pd.plant_context, "scissors")
    for b in truth.movable_bodies():
        own = demo.link_points_W(pd.station, pd.plant_context, b.name, spacing=0.01)
        distances = np.linalg.norm(cloud[:, None, :] - own[None, :, :], axis=2)
        assert np.all(distances.min(axis=0) < 1e-9)
    assert "object_points" in [
        pd.diagram.get_input_port(i).get_name() for i in range(pd.diagram.num_input_ports())
    ]
    with pytest.raises(ValueError, match="key"):
        demo.object_points_W(pd.station, pd.plant_context, "no_such_object")


def test_joint_displacements_and_success_rule():
    class _J:
        def __init__(self, name, type_, q, child="c"):
            self.name, self.type, self.q, self.child = name, type_, q, child

    class _B:
        def __init__(self, X):
            self.X_WB = X

    class _T:
        def __init__(self, joints, X):
            self.joints = joints
            self._X = X

        def joint(self, name):
            return next(j for j in self.joints if j.name == name)

        def body(self, name):
            return _B(self._X)

    X1 = np.eye(4)
    X1[:3, 3] = [0.03, 0.0, 0.0]
    before = _T(
        [
            _J("hinge", "revolute", 0.0),
            _J("slide", "prismatic", 0.0),
            _J("free", "disconnected", np.nan),
        ],
        np.eye(4),
    )
    after = _T(
        [
            _J("hinge", "revolute", np.radians(7.0)),
            _J("slide", "prismatic", 0.01),
            _J("free", "disconnected", np.nan),
        ],
        X1,
    )
    d = demo.joint_displacements(before, after)
    assert d["hinge"] == ("deg", pytest.approx(7.0))
    assert d["slide"] == ("mm", pytest.approx(10.0))
    assert d["free"] == ("mm", pytest.approx(30.0)) and d["free:rot"][1] == pytest.approx(0.0)
    assert demo.joint_moved(d, "hinge") and not demo.joint_moved(d, "slide")
    assert demo.joint_moved(d, "free")


def test_reset_does_not_rerun_the_last_command():
    from perception.evidence import PushCommand
    from systems.push_controller import Phase

    pd = demo.build_push_diagram(Scenario(camera=CameraConfig(width=32, height=24, fps=1.0)))
    default = pd.diagram.CreateDefaultContext()
    command = PushCommand(contact_point_W=[0.6, 0.0, 0.03], direction_W=[1, 0, 0], distance=0.05)
    pd.diagram.GetInputPort("command").FixValue(pd.context, command)
    pd.simulator.AdvanceTo(0.05)
    controller_context = pd.controller.GetMyContextFromRoot(pd.context)
    assert pd.controller.get_state(controller_context).phase == Phase.APPROACH
    # Copying the default context alone and re-initializing would start it again ...
    pd.context.SetTimeStateAndParametersFrom(default)
    pd.simulator.Initialize()
    assert pd.controller.get_state(controller_context).phase == Phase.APPROACH
    # ... the reset clears the command first: the controller is idle, nothing planned.
    demo.reset_push_diagram(pd, default)
    state = pd.controller.get_state(controller_context)
    assert state.phase == Phase.IDLE and state.plan is None
    assert pd.context.get_time() == 0.0


def test_short_demo_run_writes_frames_and_replay(tmp_path, capsys):
    rc = demo.run(_args(tmp_path, "--pushes", "1", "--actions", "push_minor"))
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "scissors_pivot" in out and "peak F [N]" in out
    folder = tmp_path / "out"
    pngs = sorted(p.name for p in folder.glob("*.png"))
    assert pngs == ["frame_00_start.png", "frame_01_push_minor.png"]
    import cv2

    start = cv2.imread(str(folder / "frame_00_start.png"))
    assert start.max() > 0  # the camera had taken an image (not the blank before its tick)
    html = (folder / "replay.html").read_text()
    assert len(html) > 10_000 and "<html" in html.lower()
    assert not list(folder.glob(".*.tmp"))


@pytest.mark.slow
def test_full_demo_run(tmp_path, capsys):
    rc = demo.run(_args(tmp_path))
    out = capsys.readouterr().out
    assert rc == 0, out
    assert len(list((tmp_path / "out").glob("*.png"))) == 1 + len(demo.DEFAULT_ACTIONS)
