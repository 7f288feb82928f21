"""The FeatureTracker LeafSystem: LK feature tracks from a camera's image stream.

A thin shell around :class:`perception.tracking.FeatureTrackerCore`: it owns the
ports, the periodic update at the camera rate and the abstract state; the
tracking itself lives in ``perception/tracking.py``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageLabel16I, ImageRgba8U

from perception.evidence import CameraView, FeatureTracks
from perception.tracking import FeatureTrackerCore, TrackerConfig

__all__ = ["FeatureTracker"]


class _TrackerState:
    """The abstract state: the tracker of the current interaction and its id.

    Drake clones abstract state values when it needs to (``copy.deepcopy``),
    and the update event replaces the state with a fresh copy, so a value
    stored in a context is never changed behind its back.
    """

    def __init__(
        self, core: FeatureTrackerCore, interaction: int | None, view: CameraView | None = None
    ):
        self.core = core
        self.interaction = interaction
        self.view = view  # the last frame (read-only arrays, shared by copies)

    def __deepcopy__(self, memo):
        return _TrackerState(copy.deepcopy(self.core, memo), self.interaction, self.view)


class FeatureTracker(LeafSystem):
    """Tracks LK point features in the camera images of each interaction.

    .. pydrake_system::

        name: FeatureTracker
        input_ports:
        - color_image
        - depth_image (optional)
        - label_image (optional)
        - interaction (optional)
        output_ports:
        - tracks
        - view

    Ports:
        color_image: ``ImageRgba8U`` (as ``RgbdSensor`` outputs).
        depth_image: optional ``ImageDepth32F``, metres; when connected, the
            tracks carry camera-frame ``xyz`` (NaN where depth is missing).
        label_image: optional ``ImageLabel16I``; pixels whose label is one of
            ``arm_labels`` are masked: no feature is detected there and a
            feature that enters them is lost.
        interaction: optional abstract ``int``: the id of the current
            interaction. Whenever it changes, tracking restarts on the next
            frame (fresh features, new ids). Unconnected, one interaction
            covers the whole simulation, starting at the first update.
        tracks: abstract ``FeatureTracks`` of the current interaction so far.
            Before the first frame it holds no features and no frames.
        view: abstract :class:`~perception.evidence.CameraView` of the last frame
            recorded (color, depth when connected, the arm's mask when masked), or
            None before the first: what the camera saw as the tracks' last frame (for
            re-perception from an interaction's last view).

    State: one abstract value holding the tracker of the current interaction,
    changed only by the periodic unrestricted update (every ``period_s``
    seconds from ``offset_s``). Each update reads the inputs at the context
    time and records one frame with that timestamp. Connected to a
    ``RgbdSensorDiscrete`` with the same period, the image read at time t is
    the one the sensor captured at the previous tick (its zero-order hold
    updates at the same instant).

    Args:
        K: (3, 3) camera intrinsics.
        period_s: update period, seconds (the camera rate, 1/30 s).
        offset_s: time of the first update, seconds.
        config: the tracker parameters.
        arm_labels: render labels of the arm's bodies to mask (the body
            indices, with the station's default labels).
        X_WC: optional (4, 4) pose of the static camera, copied into the tracks.
    """

    def __init__(
        self,
        K: np.ndarray,
        *,
        period_s: float = 1.0 / 30.0,
        offset_s: float = 0.0,
        config: TrackerConfig = TrackerConfig(),  # noqa: B008 (frozen dataclass)
        arm_labels: Sequence[int] = (),
        X_WC: np.ndarray | None = None,
    ):
        super().__init__()
        if not np.isfinite(period_s) or period_s <= 0:
            raise ValueError(f"period_s: expected a positive period in s, got {period_s}")
        if not np.isfinite(offset_s) or offset_s < 0:
            raise ValueError(f"offset_s: expected an offset >= 0 in s, got {offset_s}")
        self._core_template = FeatureTrackerCore(K, config=config, X_WC=X_WC)
        self._K = np.asarray(K, dtype=float)
        self._X_WC = X_WC
        self._arm_labels = np.array(sorted({int(v) for v in arm_labels}), dtype=np.int64)

        self._color = self.DeclareAbstractInputPort(
            "color_image", AbstractValue.Make(ImageRgba8U())
        )
        self._depth = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F())
        )
        self._label = self.DeclareAbstractInputPort(
            "label_image", AbstractValue.Make(ImageLabel16I())
        )
        self._interaction = self.DeclareAbstractInputPort("interaction", AbstractValue.Make(0))
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(_TrackerState(copy.deepcopy(self._core_template), None))
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, offset_s, self._update)
        self._tracks = self.DeclareAbstractOutputPort(
            "tracks",
            lambda: AbstractValue.Make(self._empty_tracks()),
            self._calc_tracks,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )
        self.DeclareAbstractOutputPort(
            "view",
            lambda: AbstractValue.Make(object()),
            self._calc_view,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )

    def _empty_tracks(self, image_size: tuple[int, int] = (1, 1)) -> FeatureTracks:
        return FeatureTracks(
            ids=np.zeros(0, np.int64),
            uv=np.zeros((0, 0, 2)),
            valid=np.zeros((0, 0), bool),
            colors=np.zeros((0, 0, 3), np.uint8),
            t=np.zeros(0),
            K=self._K,
            image_size=image_size,
            X_WC=self._X_WC,
        )

    def _update(self, context, state) -> None:
        color = self._color.Eval(context)
        rgba = np.asarray(color.data)
        if rgba.size == 0:
            return  # No image yet: nothing to track.
        interaction = (
            int(self._interaction.Eval(context)) if self._interaction.HasValue(context) else 0
        )
        previous: _TrackerState = context.get_abstract_state(self._state).get_value()
        mask = None
        if self._arm_labels.size and self._label.HasValue(context):
            labels = np.asarray(self._label.Eval(context).data)[:, :, 0]
            mask = np.isin(labels, self._arm_labels)
        depth = None
        if self._depth.HasValue(context):
            d = np.asarray(self._depth.Eval(context).data)
            if d.size:
                depth = d[:, :, 0]
        t = context.get_time()
        core = copy.deepcopy(previous.core)  # Cheap: recorded frames are shared, read-only.
        if previous.interaction != interaction or not core.started:
            core.start(rgba, t=t, mask=mask, depth=depth)
        elif t > core.last_time:
            core.step(rgba, t, mask=mask, depth=depth)
        else:
            return
        view = None
        if depth is not None:
            rgb = np.array(rgba[:, :, :3], dtype=np.uint8)
            d = np.array(depth, dtype=np.float32)
            m = None if mask is None else np.array(mask, dtype=bool)
            for a in (rgb, d, m):
                if a is not None:
                    a.setflags(write=False)
            view = CameraView(rgb, d, m)
        state.get_mutable_abstract_state(self._state).set_value(
            _TrackerState(core, interaction, view)
        )

    def _calc_view(self, context, output) -> None:
        output.set_value(context.get_abstract_state(self._state).get_value().view)

    def _calc_tracks(self, context, output) -> None:
        s: _TrackerState = context.get_abstract_state(self._state).get_value()
        if not s.core.started:
            output.set_value(self._empty_tracks())
            return
        output.set_value(s.core.tracks())
