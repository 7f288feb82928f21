"""The ClearanceCloud LeafSystem: the surfaces the fingertip must clear, from depth.

The push controller plans its approach over the objects' points (``object_points``):
without them it cannot know how high a door's top edge stands. In the exploring loop the
Python side hands it the depth points above the table each push
(:meth:`diagrams.interactive_perception.InteractivePerception.clearance_points`); this
system does the same inside a diagram: the camera's depth image back-projected into the
world, kept above the table inside the workspace box, the arm's own pixels (from the
label image) replaced by the depth last seen there without the arm
(:func:`perception.depth_cloud.fill_hidden`), thinned to one point per voxel, and joined
with any other points given (e.g. a model's link boxes at its current estimate).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageLabel16I

from perception.depth_cloud import depth_points_W, fill_hidden, in_workspace, voxel_thin

__all__ = ["ClearanceCloud"]


class ClearanceCloud(LeafSystem):
    """World points of the objects in view, for the push controller's approach.

    .. pydrake_system::

        name: ClearanceCloud
        input_ports:
        - depth_image
        - label_image (optional)
        - extra_points (optional)
        output_ports:
        - points
        - depth_points

    Ports:
        depth_image: ``ImageDepth32F``, metres (as ``RgbdSensor`` outputs).
        label_image: optional ``ImageLabel16I``; pixels whose label is one of
            ``arm_labels`` show the arm, and the depth last seen there without it is used.
        extra_points: optional abstract (N, 3) world points (or None) appended to the
            output, e.g. ``ConfigurationEstimator``'s ``object_points``.
        points: abstract (M, 3) world points, m: the depth points above ``min_height_m``
            inside the box ``workspace_min_W``..``workspace_max_W``, one per ``voxel_m``
            voxel, then ``known_points``, then the extra points. Before any depth
            arrives, only the known and extra points (or an empty (0, 3) array).
        depth_points: the depth points alone: what the camera shows now (for
            :class:`systems.target_configuration_planner.TargetConfigurationPlanner`'s
            first-touch correction of its contact points).

    State: one abstract value, the depth last seen at each pixel without the arm, updated
    every ``period_s`` by a periodic unrestricted update. The output is computed from
    the images when evaluated (the controller reads it once per planned push).

    Args:
        K: (3, 3) camera intrinsics.
        X_WC: (4, 4) pose of the static camera in the world.
        arm_labels: render labels of the arm's bodies.
        workspace_min_W, workspace_max_W: the box the points must lie in, world, m.
        min_height_m: the points must be higher than this (the table top is at 0), m.
        voxel_m: thinning voxel, m (> 0).
        period_s: how often the seen-depth memory is refreshed, s.
        known_points: (K, 3) world points seen before this system started (e.g. the
            explored scene's, where the arm parked after the last push now hides a door's
            top edge), always in ``points``; a surface that has moved since only makes the
            approach rise higher than it needs to. None: none.

    Raises:
        ValueError: bad intrinsics, pose, box, voxel or period.
    """

    def __init__(
        self,
        K: np.ndarray,
        X_WC: np.ndarray,
        *,
        arm_labels: Sequence[int] = (),
        workspace_min_W: Sequence[float] = (0.25, -0.6, -0.01),
        workspace_max_W: Sequence[float] = (1.2, 0.6, 1.0),
        min_height_m: float = 0.008,
        voxel_m: float = 0.01,
        period_s: float = 0.5,
        known_points: np.ndarray | None = None,
    ):
        super().__init__()
        K = np.asarray(K, dtype=float)
        X_WC = np.asarray(X_WC, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K: expected (3, 3) intrinsics with positive focal lengths, got {K}")
        if X_WC.shape != (4, 4) or not np.all(np.isfinite(X_WC)):
            raise ValueError(f"X_WC: expected a finite (4, 4) pose, got shape {X_WC.shape}")
        lo = np.asarray(workspace_min_W, dtype=float)
        hi = np.asarray(workspace_max_W, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise ValueError(
                f"workspace_min_W, workspace_max_W: expected 3-vectors with min < max, got "
                f"{workspace_min_W}, {workspace_max_W}"
            )
        for name, value in (("voxel_m", voxel_m), ("period_s", period_s)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive value, got {value}")
        if not np.isfinite(min_height_m):
            raise ValueError(f"min_height_m: expected a finite height in m, got {min_height_m}")
        known = np.zeros((0, 3)) if known_points is None else np.asarray(known_points, float)
        if known.ndim != 2 or known.shape[1] != 3 or not np.all(np.isfinite(known)):
            raise ValueError(
                f"known_points: expected finite (K, 3) points, got shape {known.shape}"
            )
        self._known = known.copy()
        self._K, self._X_WC, self._lo, self._hi = K, X_WC, lo, hi
        self._min_height = float(min_height_m)
        self._voxel = float(voxel_m)
        self._arm_labels = np.array(sorted({int(v) for v in arm_labels}), dtype=np.int64)
        self._depth = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F())
        )
        self._label = self.DeclareAbstractInputPort(
            "label_image", AbstractValue.Make(ImageLabel16I())
        )
        self._extra = self.DeclareAbstractInputPort("extra_points", AbstractValue.Make(object()))
        self._seen = self.DeclareAbstractState(AbstractValue.Make(np.full((0, 0), np.nan)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(float(period_s), 0.0, self._remember)
        self.DeclareAbstractOutputPort(
            "points", lambda: AbstractValue.Make(np.zeros((0, 3))), self._calc
        )
        # Cached like every output: ``points`` reads it, so the back-projection of a
        # planned push's depth image runs once for the controller and the planner.
        self._depth_out = self.DeclareAbstractOutputPort(
            "depth_points",
            lambda: AbstractValue.Make(np.zeros((0, 3))),
            lambda c, o: o.set_value(self._depth_points(c)),
        )

    def _images(self, context) -> tuple[np.ndarray, np.ndarray] | None:
        """The depth image (H, W) and the arm's pixels (H, W) now; None without depth."""
        if not self._depth.HasValue(context):
            return None
        image = self._depth.Eval(context)
        if image.width() == 0 or image.height() == 0:
            return None
        depth = np.array(image.data, dtype=float)[:, :, 0]
        arm = np.zeros(depth.shape, dtype=bool)
        if self._label.HasValue(context) and len(self._arm_labels):
            labels = np.asarray(self._label.Eval(context).data)[:, :, 0]
            if labels.shape == depth.shape:
                arm = np.isin(labels, self._arm_labels)
        return depth, arm

    def _remember(self, context, state) -> None:
        images = self._images(context)
        if images is None:
            return
        seen = context.get_abstract_state(self._seen).get_value()
        _, seen = fill_hidden(*images, seen if seen.size else None)
        state.get_mutable_abstract_state(self._seen).set_value(seen)

    def _depth_points(self, context) -> np.ndarray:
        images = self._images(context)
        if images is None:
            return np.zeros((0, 3))
        seen = context.get_abstract_state(self._seen).get_value()
        filled, _ = fill_hidden(*images, seen if seen.size else None)
        p_W = depth_points_W(filled, self._K, self._X_WC)
        return voxel_thin(p_W[in_workspace(p_W, self._lo, self._hi, self._min_height)], self._voxel)

    def _calc(self, context, output) -> None:
        parts = [self._depth_out.Eval(context), self._known]
        if self._extra.HasValue(context):
            extra = self._extra.Eval(context)
            if extra is not None:
                extra = np.asarray(extra, dtype=float).reshape(-1, 3)
                parts.append(extra[np.isfinite(extra).all(axis=1)])
        output.set_value(np.concatenate(parts))
