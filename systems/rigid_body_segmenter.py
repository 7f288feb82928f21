"""A LeafSystem shell around :func:`perception.segmentation.segment_rigid_bodies`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from perception.evidence import FeatureTracks, Segmentation
from perception.segmentation import (
    DEFAULT_BASELINE,
    DEFAULT_PREDICTORS,
    Predictor,
    SegmentationConfig,
    segment_rigid_bodies,
)

__all__ = ["RigidBodySegmenter"]


def _empty_segmentation(message: str, ids: np.ndarray | None = None) -> Segmentation:
    ids = np.zeros(0, np.int64) if ids is None else ids
    return Segmentation(
        feature_ids=ids,
        labels=np.full(ids.shape[0], -1, dtype=np.int64),
        num_bodies=0,
        ok=False,
        message=message,
    )


class RigidBodySegmenter(LeafSystem):
    """Groups the tracked features of an interaction into rigid bodies (factor 1, 3-D).

    .. pydrake_system::

        name: RigidBodySegmenter
        input_ports:
        - tracks
        - prior_bodies (optional)
        output_ports:
        - segmentation

    Ports:
        tracks: abstract ``FeatureTracks`` of the current interaction.
        segmentation: abstract ``Segmentation`` over the same features. When the
            input is unconnected, empty or too small (fewer than 8 usable
            features, fewer than 2 frames, an image of the wrong size), the
            output is ``Segmentation(ok=False, message=...)`` with every
            feature labelled -1: inside a running diagram too little evidence
            is a state, never an exception. No relative motion at all gives one
            body with ``no_relative_motion=True``.
        prior_bodies: optional abstract ``dict`` body id -> (M, 3) world points: the
            bodies of the model so far, where their features were last seen (see
            ``segment_rigid_bodies``). Unconnected or empty: no prior. A value that is
            not such a dict is reported on the output like any bad input.

    When it analyses: the output is computed on demand and cached by Drake
    until the ``tracks`` or ``prior_bodies`` input changes. The segmentation of 500 features over
    300 frames takes seconds, so it must not run every frame; with a cached
    output it runs exactly when a downstream consumer (the shape-and-motion
    estimator, evaluated by the orchestrator at the end of an interaction)
    asks for it, and at most once per new ``FeatureTracks`` (or prior) value. The
    random generator is re-seeded from ``seed`` for every computation, so the same
    tracks and prior always give the same segmentation.

    Args:
        predictors: the pairwise predictors (default: the thesis's six).
        baseline: the spatial priors among them (see ``segment_rigid_bodies``).
        config: the segmentation parameters.
        seed: seed of the generator passed to the randomized predictors.

    Raises:
        ValueError: for a config of the wrong type or a non-callable predictor.
    """

    def __init__(
        self,
        *,
        predictors: Sequence[Predictor] = DEFAULT_PREDICTORS,
        baseline: Sequence[Predictor] = DEFAULT_BASELINE,
        config: SegmentationConfig = SegmentationConfig(),  # noqa: B008 (frozen dataclass)
        seed: int = 0,
    ):
        super().__init__()
        if not isinstance(config, SegmentationConfig):
            raise ValueError(f"config: expected a SegmentationConfig, got {type(config).__name__}")
        predictors = tuple(predictors)
        for p in (*predictors, *baseline):
            if not callable(p):
                raise ValueError(f"predictors: expected callables, got {type(p).__name__}")
        self._predictors = predictors
        self._baseline = tuple(baseline)
        self._config = config
        self._seed = int(seed)
        self._tracks = self.DeclareAbstractInputPort(
            "tracks",
            AbstractValue.Make(
                FeatureTracks(
                    ids=np.zeros(0, np.int64),
                    uv=np.zeros((0, 0, 2)),
                    valid=np.zeros((0, 0), bool),
                    colors=np.zeros((0, 0, 3), np.uint8),
                    t=np.zeros(0),
                    K=np.eye(3),
                    image_size=(1, 1),
                )
            ),
        )
        self._prior = self.DeclareAbstractInputPort("prior_bodies", AbstractValue.Make({}))
        self._segmentation = self.DeclareAbstractOutputPort(
            "segmentation",
            lambda: AbstractValue.Make(_empty_segmentation("no tracks yet")),
            self._calc,
            prerequisites_of_calc={
                self.input_port_ticket(self._tracks.get_index()),
                self.input_port_ticket(self._prior.get_index()),
            },
        )

    def _calc(self, context, output) -> None:
        if not self._tracks.HasValue(context):
            output.set_value(_empty_segmentation("the tracks input is not connected"))
            return
        tracks = self._tracks.Eval(context)
        if not isinstance(tracks, FeatureTracks):
            output.set_value(
                _empty_segmentation(f"expected FeatureTracks, got {type(tracks).__name__}")
            )
            return
        if tracks.num_features == 0:
            output.set_value(_empty_segmentation("no tracked features yet"))
            return
        prior = self._prior.Eval(context) if self._prior.HasValue(context) else {}
        if not isinstance(prior, dict):
            output.set_value(
                _empty_segmentation(
                    f"prior_bodies: expected a dict of body id -> points, got "
                    f"{type(prior).__name__}",
                    tracks.ids,
                )
            )
            return
        try:
            seg = segment_rigid_bodies(
                tracks,
                predictors=self._predictors,
                baseline=self._baseline,
                config=self._config,
                rng=np.random.default_rng(self._seed),
                prior_bodies=prior,
            )
        except ValueError as e:  # too little evidence, reported on the port
            seg = _empty_segmentation(f"cannot segment yet: {e}", tracks.ids)
        output.set_value(seg)
