"""Tests of the ClearanceCloud system and its depth-cloud functions, on hand-made images
from a camera looking straight down at a table with a block on it."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageDepth32F, ImageLabel16I

from perception.depth_cloud import depth_points_W, fill_hidden, in_workspace
from systems.clearance_cloud import ClearanceCloud

W, H = 64, 48
K = np.array([[100.0, 0, W / 2 - 0.5], [0, 100.0, H / 2 - 0.5], [0, 0, 1]])
#: 1 m above (0.6, 0, 0), looking down: camera x = world x, camera y = -world y.
X_WC = np.eye(4)
X_WC[:3, :3] = np.diag([1.0, -1.0, -1.0])
X_WC[:3, 3] = [0.6, 0.0, 1.0]
ARM = 7


def _scene():
    """Depth: the table (1.0 m away) with a 0.2 m block under the image centre."""
    depth = np.full((H, W), 1.0)
    depth[16:32, 24:40] = 0.8
    return depth


def _images(depth, labels):
    d = ImageDepth32F(W, H)
    d.mutable_data[:, :, 0] = depth
    lab = ImageLabel16I(W, H)
    lab.mutable_data[:, :, 0] = labels
    return d, lab


def test_depth_points_and_workspace():
    depth = _scene()
    depth[0, 0] = np.nan
    depth[0, 1] = 0.0
    p = depth_points_W(depth, K, X_WC)
    assert p.shape == (H * W - 2, 3)
    top = p[np.isclose(p[:, 2], 0.2)]
    assert len(top) == 16 * 16
    np.testing.assert_allclose(np.median(top[:, :2], axis=0), [0.6, 0.0], atol=0.01)
    keep = in_workspace(p, (0.25, -0.6, -0.01), (1.2, 0.6, 1.0), 0.008)
    assert keep.sum() == len(top)  # the table (z = 0) is not above it
    with pytest.raises(ValueError, match="depth"):
        depth_points_W(np.zeros(5), K, X_WC)
    with pytest.raises(ValueError, match="K, X_WC"):
        depth_points_W(depth, np.eye(2), X_WC)


def test_fill_hidden_keeps_the_last_depth_seen_without_the_arm():
    depth = _scene()
    hidden = np.zeros((H, W), bool)
    filled, seen = fill_hidden(depth, hidden, None)
    np.testing.assert_array_equal(filled, depth)
    arm = depth.copy()
    arm[10:30, 20:30] = 0.5  # the arm in front of part of the block
    hidden[10:30, 20:30] = True
    filled, seen2 = fill_hidden(arm, hidden, seen)
    np.testing.assert_array_equal(filled, depth)
    np.testing.assert_array_equal(seen2, depth)
    never, _ = fill_hidden(arm, hidden, None)
    assert np.isnan(never[hidden]).all() and np.array_equal(never[~hidden], depth[~hidden])
    with pytest.raises(ValueError, match="hidden"):
        fill_hidden(depth, hidden[:3], None)


def test_the_system_outputs_the_block_and_the_extra_points_and_remembers_what_the_arm_hides():
    cloud = ClearanceCloud(K, X_WC, arm_labels=[ARM], voxel_m=0.01, period_s=0.5)
    context = cloud.CreateDefaultContext()
    port = cloud.GetOutputPort("points")
    assert port.Eval(context).shape == (0, 3)  # no depth yet
    labels = np.zeros((H, W), np.int16)
    depth_image, label_image = _images(_scene(), labels)
    cloud.GetInputPort("depth_image").FixValue(context, depth_image)
    cloud.GetInputPort("label_image").FixValue(context, label_image)
    block = port.Eval(context)
    assert len(block) > 10 and np.allclose(block[:, 2], 0.2)
    assert block[:, 0].min() > 0.5 and block[:, 0].max() < 0.7
    extra = np.array([[0.5, 0.1, 0.3], [np.nan, 0.0, 0.0]])
    cloud.GetInputPort("extra_points").FixValue(context, extra)
    with_extra = port.Eval(context)
    assert len(with_extra) == len(block) + 1
    np.testing.assert_array_equal(with_extra[-1], extra[0])
    # The arm comes in, high above the block, and hides all of it.
    arm_depth = _scene()
    arm_depth[:, 20:44] = 0.3
    arm_labels = labels.copy()
    arm_labels[:, 20:44] = ARM
    cloud.GetInputPort("extra_points").FixValue(context, None)
    # The periodic update (at 0 and 0.5 s) remembers the block before the arm comes.
    Simulator(cloud, context).AdvanceTo(0.6)
    fresh = cloud.CreateDefaultContext()
    for c in (context, fresh):
        depth_image, label_image = _images(arm_depth, arm_labels)
        cloud.GetInputPort("depth_image").FixValue(c, depth_image)
        cloud.GetInputPort("label_image").FixValue(c, label_image)
    # Remembered: the block is still there; never seen without the arm: nothing.
    np.testing.assert_allclose(port.Eval(context), block)
    assert len(port.Eval(fresh)) == 0


def test_bad_arguments():
    with pytest.raises(ValueError, match="K"):
        ClearanceCloud(np.zeros((3, 3)), X_WC)
    with pytest.raises(ValueError, match="X_WC"):
        ClearanceCloud(K, np.eye(3))
    with pytest.raises(ValueError, match="workspace"):
        ClearanceCloud(K, X_WC, workspace_min_W=(1, 0, 0), workspace_max_W=(0, 1, 1))
    with pytest.raises(ValueError, match="voxel_m"):
        ClearanceCloud(K, X_WC, voxel_m=0.0)
    with pytest.raises(ValueError, match="period_s"):
        ClearanceCloud(K, X_WC, period_s=-1.0)


def test_known_points_are_always_in_the_output():
    known = np.array([[0.6, 0.1, 0.3], [0.62, 0.1, 0.3]])
    cloud = ClearanceCloud(K, X_WC, known_points=known)
    context = cloud.CreateDefaultContext()
    np.testing.assert_array_equal(cloud.GetOutputPort("points").Eval(context), known)
    depth_image, label_image = _images(_scene(), np.zeros((H, W), np.int16))
    cloud.GetInputPort("depth_image").FixValue(context, depth_image)
    points = cloud.GetOutputPort("points").Eval(context)
    np.testing.assert_array_equal(points[-2:], known)
    depth = cloud.GetOutputPort("depth_points").Eval(context)
    assert len(depth) == len(points) - 2 and np.allclose(depth[:, 2], 0.2)
    with pytest.raises(ValueError, match="known_points"):
        ClearanceCloud(K, X_WC, known_points=np.zeros((2, 2)))
