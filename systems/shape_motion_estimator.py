"""A LeafSystem shell around :func:`perception.shape_motion.estimate_shape_and_motion`."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from perception.evidence import BodyMotion, BodyMotions, FeatureTracks, Segmentation
from perception.shape_motion import MODES, ShapeMotionConfig, estimate_shape_and_motion

__all__ = ["ShapeMotionEstimator"]


class ShapeMotionEstimator(LeafSystem):
    """Estimates the 3-D shape and motion of every segmented rigid body (factor 2).

    .. pydrake_system::

        name: ShapeMotionEstimator
        input_ports:
        - tracks
        - segmentation
        output_ports:
        - body_motions

    Ports:
        tracks: abstract ``FeatureTracks`` (with ``xyz`` for ``mode="rgbd"``).
        segmentation: abstract ``Segmentation`` of those tracks.
        body_motions: abstract ``BodyMotions``, one ``BodyMotion`` per body of the
            segmentation. Unconnected or empty inputs give no bodies; inputs that
            do not fit together (segmentation ids missing from the tracks, RGB-D
            mode without depth) give bodies with ``ok=False`` and the reason as
            their ``message``: inside a diagram that is a state, not an error.

    The output is computed on demand and cached by Drake until one of the two
    inputs changes (the estimate is expensive: bundle adjustment per body in
    monocular mode).

    Args:
        mode: ``"rgbd"`` or ``"monocular"``.
        config: the estimator parameters.

    Raises:
        ValueError: for an unknown mode or a config of the wrong type.
    """

    def __init__(
        self,
        *,
        mode: str = "rgbd",
        config: ShapeMotionConfig = ShapeMotionConfig(),  # noqa: B008 (frozen dataclass)
    ):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
        if not isinstance(config, ShapeMotionConfig):
            raise ValueError(f"config: expected a ShapeMotionConfig, got {type(config).__name__}")
        self._mode = mode
        self._config = config
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(_empty_tracks()))
        self._segmentation = self.DeclareAbstractInputPort(
            "segmentation",
            AbstractValue.Make(
                Segmentation(feature_ids=np.zeros(0, np.int64), labels=np.zeros(0), num_bodies=0)
            ),
        )
        self._output = self.DeclareAbstractOutputPort(
            "body_motions",
            lambda: AbstractValue.Make(BodyMotions(bodies=(), t=np.zeros(0), mode=self._mode)),
            self._calc,
            prerequisites_of_calc={
                self.input_port_ticket(self._tracks.get_index()),
                self.input_port_ticket(self._segmentation.get_index()),
            },
        )

    @property
    def mode(self) -> str:
        return self._mode

    def _calc(self, context, output) -> None:
        tracks = self._tracks.Eval(context) if self._tracks.HasValue(context) else None
        seg = self._segmentation.Eval(context) if self._segmentation.HasValue(context) else None
        t = tracks.t if isinstance(tracks, FeatureTracks) else np.zeros(0)
        if not isinstance(tracks, FeatureTracks) or not isinstance(seg, Segmentation):
            output.set_value(BodyMotions(bodies=(), t=t, mode=self._mode))
            return
        try:
            motions = estimate_shape_and_motion(tracks, seg, mode=self._mode, config=self._config)
        except ValueError as e:
            num_t = tracks.num_frames
            bodies = tuple(
                BodyMotion(
                    body=b,
                    feature_rows=np.zeros(0, np.int64),
                    points=np.zeros((0, 3)),
                    poses=np.full((num_t, 4, 4), np.nan),
                    scale_known=self._mode == "rgbd",
                    ok=False,
                    message=str(e),
                )
                for b in range(seg.num_bodies)
            )
            motions = BodyMotions(bodies=bodies, t=t, mode=self._mode, X_WC=tracks.X_WC)
        output.set_value(motions)


def _empty_tracks() -> FeatureTracks:
    return FeatureTracks(
        ids=np.zeros(0, np.int64),
        uv=np.zeros((0, 0, 2)),
        valid=np.zeros((0, 0), bool),
        colors=np.zeros((0, 0, 3), np.uint8),
        t=np.zeros(0),
        K=np.eye(3),
        image_size=(1, 1),
    )
