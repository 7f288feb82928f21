"""System tests of the FeatureTracker LeafSystem with fixed inputs and a tiny image sequence."""

import cv2
import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageLabel16I, ImageRgba8U

from systems.feature_tracker import FeatureTracker

W, H = 160, 120
K = np.array([[150.0, 0, W / 2 - 0.5], [0, 150.0, H / 2 - 0.5], [0, 0, 1]])
PERIOD = 1.0 / 30.0


def _texture():
    rng = np.random.default_rng(0)
    img = np.full((H, W), 100, np.uint8)
    noise = cv2.GaussianBlur(rng.uniform(0, 255, (60, 80)).astype(np.float32), (0, 0), 1.2)
    img[30:90, 40:120] = cv2.normalize(noise, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def _rgba(gray):
    image = ImageRgba8U(W, H)
    image.mutable_data[:, :, :3] = gray[:, :, None]
    image.mutable_data[:, :, 3] = 255
    return image


class _MovingTexture(LeafSystem):
    """Outputs the texture shifted right by ``speed`` px per second."""

    def __init__(self, speed):
        super().__init__()
        self._base = _texture()
        self._speed = speed
        self.DeclareAbstractOutputPort("rgb", lambda: AbstractValue.Make(ImageRgba8U()), self._calc)

    def _calc(self, context, output):
        M = np.float32([[1, 0, self._speed * context.get_time()], [0, 1, 0]])
        shifted = cv2.warpAffine(self._base, M, (W, H), borderValue=100)
        output.set_value(_rgba(shifted))


def test_ports_and_empty_output():
    dut = FeatureTracker(K)
    names = [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())]
    assert names == ["color_image", "depth_image", "label_image", "interaction"]
    names = [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())]
    assert names == ["tracks", "view"]
    context = dut.CreateDefaultContext()
    tracks = dut.GetOutputPort("tracks").Eval(context)
    assert tracks.num_features == 0 and tracks.num_frames == 0
    assert dut.GetOutputPort("view").Eval(context) is None


def test_tracks_a_moving_texture_in_a_diagram():
    builder = DiagramBuilder()
    source = builder.AddSystem(_MovingTexture(speed=30.0))  # 1 px per frame.
    dut = builder.AddSystem(FeatureTracker(K, period_s=PERIOD))
    builder.Connect(source.get_output_port(0), dut.GetInputPort("color_image"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.2 + 1e-9)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    tracks = dut.GetOutputPort("tracks").Eval(context)
    assert tracks.num_frames == 7
    np.testing.assert_allclose(tracks.t, np.arange(7) * PERIOD, atol=1e-9)
    assert tracks.num_features > 20
    ok = tracks.valid[:, -1]
    assert ok.mean() > 0.8
    d = tracks.uv[ok, -1] - tracks.uv[ok, 0]
    np.testing.assert_allclose(np.median(d, axis=0), [6.0, 0.0], atol=0.15)
    assert tracks.xyz is None


def test_arm_labels_mask_depth_and_interaction_restart():
    dut = FeatureTracker(K, period_s=PERIOD, arm_labels=[7, 8])
    context = dut.CreateDefaultContext()
    gray = _texture()
    dut.GetInputPort("color_image").FixValue(context, _rgba(gray))
    label = ImageLabel16I(W, H)
    label.mutable_data[:, :, 0] = 1
    label.mutable_data[:, :80, 0] = 8  # The arm covers the left half.
    dut.GetInputPort("label_image").FixValue(context, label)
    depth = ImageDepth32F(W, H)
    depth.mutable_data[:] = 0.75
    dut.GetInputPort("depth_image").FixValue(context, depth)
    dut.GetInputPort("interaction").FixValue(context, 3)
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(0.1 + 1e-9)
    tracks = dut.GetOutputPort("tracks").Eval(context)
    assert tracks.num_frames == 4
    assert tracks.num_features > 5
    assert np.all(tracks.uv[:, 0, 0] > 80)  # None on the arm (nor right at its edge).
    assert tracks.valid.all()  # A static image: nothing is lost.
    np.testing.assert_allclose(tracks.xyz[:, :, 2], 0.75)
    # The last frame's view: color, depth and the arm's (ungrown) mask.
    view = dut.GetOutputPort("view").Eval(context)
    np.testing.assert_array_equal(view.rgb[:, :, 0], gray)
    np.testing.assert_allclose(view.depth, 0.75)
    assert view.mask[:, :80].all() and not view.mask[:, 80:].any()
    first_ids = tracks.ids.copy()
    # A new interaction restarts tracking with fresh ids at the current time.
    dut.GetInputPort("interaction").FixValue(context, 4)
    simulator.AdvanceTo(0.2 + 1e-9)
    tracks = dut.GetOutputPort("tracks").Eval(context)
    assert tracks.ids.min() > first_ids.max()
    assert tracks.t[0] == pytest.approx(4 * PERIOD)
    assert tracks.num_frames == 3


def test_bad_construction_raises():
    with pytest.raises(ValueError, match="period_s"):
        FeatureTracker(K, period_s=0.0)
    with pytest.raises(ValueError, match="K"):
        FeatureTracker(np.eye(2))
