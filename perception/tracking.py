"""Pyramidal Lucas-Kanade feature tracking (thesis 6.2.1 and 7.2) with OpenCV.

:class:`FeatureTrackerCore` detects up to 500 good features to track (Shi-Tomasi,
``cv2.goodFeaturesToTrack``) in the first image of an interaction, tracks them
frame to frame with pyramidal LK (``cv2.calcOpticalFlowPyrLK``), and checks
every step forward and backward: a feature whose backward-tracked position
misses its start by more than ``fb_threshold_px`` is *lost* from that frame
on. A lost feature is never reused or re-detected: its id stays retired.

Beyond the thesis, drift correction (``TrackerConfig.anchor_max_px``): frame-to-frame
LK accumulates its per-frame error, and on rendered images of a body that slides
steadily by under a pixel per frame the tracks lag behind the body by about 5 % of
its motion (a shelf pushed 27 cm: 4 px, 1-2 cm in 3-D, enough to break the body's
rigidity). After each frame-to-frame step every feature is therefore refined by LK
from its first appearance (the first image) into the new image, starting from the
frame-to-frame estimate (``cv2.OPTFLOW_USE_INITIAL_FLOW``); the refinement is kept
where it converges, tracks back to the feature's first position within
``fb_threshold_px`` and lies within ``anchor_max_px`` of the frame-to-frame estimate.
Where the body has turned so far that its first appearance no longer matches, the
check fails and the frame-to-frame estimate stands.

A boolean mask (True = pixels to ignore, e.g. the robot arm seen in the label
image) keeps detection off those pixels, and a feature that enters the mask
during tracking is lost, since the arm's motion is no evidence about the object.
The tracker also records, per feature, its least distance to the (ungrown) mask over
the frames where it was valid (``FeatureTracks.arm_distance_px``, by
``cv2.distanceTransform``): the pyramid's coarse levels see far past the LK window, and
features up to about 15 px from the fingertip were measured dragged along the arm's edge
by a retract (benchmarks/results/tracking.md); the segmentation drops a body made only
of such features.

Per feature and frame the tracker records the image position ``(u, v)``, the
RGB colour under it and, given a depth image and the intrinsics ``K``, the
camera-frame 3-D point ``xyz`` (NaN where the depth is missing).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.evidence import FeatureTracks, as_frozen_array

__all__ = [
    "FeatureTrackerCore",
    "TrackerConfig",
    "backproject",
    "find_again",
    "moving_features",
    "scene_moved",
]


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    """Parameters of the LK tracker (defaults: thesis 6.4, 500 features at 640x480).

    Fields:
        max_features: features detected in the first frame (thesis: 500).
        quality_level: Shi-Tomasi quality relative to the best corner (OpenCV).
        min_distance_px: minimum distance between detected features, pixels.
        block_size: corner detection window, pixels.
        window_size: LK search window, pixels (odd).
        pyramid_levels: LK pyramid levels above the base image.
        max_iterations: LK iterations per level.
        epsilon: LK convergence threshold, pixels.
        fb_threshold_px: forward-backward error above which a feature is lost, pixels.
        mask_dilation_px: the ignore mask is grown by this many pixels, so that
            features right at its edge are not used either.
        detect_margin_px: features are detected at least this much farther from the
            (grown) mask: an LK window (``window_size``) that straddles the arm's edge
            follows the arm as it moves away. Measured (benchmarks/tracking.py,
            benchmarks/results/tracking.md): on the refrigerator, explore seed 0, push 3,
            nine features on the closed door, detected 5-14 px from the fingertip at the
            push's start, were dragged 8.5 px (18 mm) upward by the retract, the truth
            still, and formed a spurious moving body; with 12 px none is. But 12 px also
            takes the features of a thin link next to the fingertip: the scissors task
            (seed 0) then saw 11 features on the pushed blade instead of 47 and failed
            where it reached before. Off (0) by default.
        min_eig_threshold: OpenCV's minimum eigenvalue threshold for LK.
        anchor_max_px: drift correction against the first image (see the module
            docstring): the largest correction accepted, pixels; 0 disables it
            (plain frame-to-frame tracking, as in the thesis).
    """

    max_features: int = 500
    quality_level: float = 0.01
    min_distance_px: float = 5.0
    block_size: int = 7
    window_size: int = 21
    pyramid_levels: int = 3
    max_iterations: int = 30
    epsilon: float = 0.01
    fb_threshold_px: float = 1.0
    mask_dilation_px: int = 3
    detect_margin_px: int = 0
    min_eig_threshold: float = 1e-4
    anchor_max_px: float = 2.0

    def __post_init__(self):
        if self.max_features < 1:
            raise ValueError(f"max_features: expected >= 1, got {self.max_features}")
        if not 0 < self.quality_level < 1:
            raise ValueError(f"quality_level: expected in (0, 1), got {self.quality_level}")
        if self.window_size < 3 or self.window_size % 2 == 0:
            raise ValueError(f"window_size: expected an odd size >= 3, got {self.window_size}")
        if self.fb_threshold_px <= 0:
            raise ValueError(f"fb_threshold_px: expected > 0, got {self.fb_threshold_px}")
        if not np.isfinite(self.anchor_max_px) or self.anchor_max_px < 0:
            raise ValueError(
                f"anchor_max_px: expected a finite value >= 0, got {self.anchor_max_px}"
            )
        if self.pyramid_levels < 0 or self.mask_dilation_px < 0:
            raise ValueError("pyramid_levels, mask_dilation_px: expected >= 0")
        if int(self.detect_margin_px) < 0:
            raise ValueError(f"detect_margin_px: expected >= 0, got {self.detect_margin_px}")


def backproject(K: np.ndarray, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Camera-frame 3-D points of pixels ``uv`` at depths ``depth``.

    Args:
        K: (3, 3) intrinsics.
        uv: (N, 2) pixel positions.
        depth: (N,) depth along the optical axis, metres (NaN, 0 or inf = missing).

    Returns:
        (N, 3) points in the camera frame (+z forward, +x right, +y down),
        metres; NaN rows where the depth is missing.
    """
    K = np.asarray(K, dtype=float)
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    z = np.asarray(depth, dtype=float).reshape(-1).copy()
    z[~np.isfinite(z) | (z <= 0)] = np.nan
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.column_stack([x * z, y * z, z])


def moving_features(tracks: FeatureTracks, *, min_px: float = 4.0) -> np.ndarray:
    """(N,) whether each feature moved: its image position was, in some valid frame,
    more than ``min_px`` pixels from its first valid position.

    The largest excursion, not the net displacement, so a part that swings back (a
    door on a spring, a lid that falls shut) counts as moved.
    """
    if not np.isfinite(min_px) or min_px <= 0:
        raise ValueError(f"min_px: expected a positive number of pixels, got {min_px}")
    n = tracks.num_features
    if n == 0 or tracks.num_frames == 0:
        return np.zeros(n, dtype=bool)
    valid = np.asarray(tracks.valid, dtype=bool)
    has = valid.any(axis=1)
    first = np.argmax(valid, axis=1)
    start = tracks.uv[np.arange(n), first]  # (N, 2); rows without a valid frame unused
    with np.errstate(invalid="ignore"):
        d = np.linalg.norm(tracks.uv - start[:, None, :], axis=2)
    d = np.where(valid, d, 0.0)
    return has & (d.max(axis=1) > min_px)


def scene_moved(
    tracks: FeatureTracks, *, min_px: float = 4.0, min_features: int = 8, min_fraction=0.02
) -> bool:
    """Whether something in view moved: at least ``max(min_features, min_fraction * N)``
    of the ``N`` tracked features moved more than ``min_px`` pixels
    (:func:`moving_features`). A few features sliding along an occluding edge (the
    arm's) are not motion; a body too small for ``min_features`` features could not be
    segmented anyway (the segmenter drops clusters of fewer than 8 features)."""
    if int(min_features) < 1:
        raise ValueError(f"min_features: expected >= 1, got {min_features}")
    if not 0 <= float(min_fraction) < 1:
        raise ValueError(f"min_fraction: expected a value in [0, 1), got {min_fraction}")
    moving = int(np.count_nonzero(moving_features(tracks, min_px=min_px)))
    return moving >= max(int(min_features), float(min_fraction) * tracks.num_features)


def find_again(
    first_image: np.ndarray,
    image: np.ndarray,
    uv0: np.ndarray,
    guess_uv: np.ndarray,
    *,
    warp: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    config: TrackerConfig = TrackerConfig(),  # noqa: B008 (frozen dataclass)
    max_level: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Finds features of ``first_image`` again in a later ``image``, near a predicted place.

    Frame-to-frame tracking loses a feature for good once something covers it (the arm
    pushing the link it lies on); when the cover has gone, the feature can be looked for
    again by LK straight from the first image, started where a motion estimate puts it.
    A link that turned makes its first appearance a poor template (LK's window does not
    turn), so ``warp``, a homography of ``first_image`` toward ``image`` (e.g. the one a
    link's predicted motion induces through its plane), is applied first: LK then only
    corrects what the prediction left, from ``warp @ uv0`` in the warped image. A feature
    is found where LK converges, tracks back within ``config.fb_threshold_px`` and lies
    inside ``image`` and off ``mask`` (grown by ``config.mask_dilation_px``). The search
    is local (``max_level`` pyramid levels, not the tracker's: the coarse levels' windows
    span much of the image, where the warp, right for one link only, misplaces the rest).

    Args:
        first_image: (H, W, 3) RGB, (H, W, 4) RGBA or (H, W) grey uint8 image in which the
            features were at ``uv0``.
        image: the later image, same size and kind.
        uv0: (N, 2) the features' positions in ``first_image``, pixels.
        guess_uv: (N, 2) their predicted positions in ``image``, pixels.
        warp: optional (3, 3) homography applied to ``first_image`` first.
        mask: optional (H, W) bool, True where a feature may not be found (the arm).
        config: the LK parameters (window, iterations, thresholds).
        max_level: LK pyramid levels above the base image (the guess must be within
            about ``window_size * 2**max_level / 2`` pixels).

    Returns:
        ``(uv, found)``: (N, 2) positions in ``image`` (NaN where not found) and (N,) bool.

    Raises:
        ValueError: images of other sizes or kinds, arrays of the wrong shape, a singular
            ``warp``.
    """
    first = _as_rgb("first_image", first_image)
    later = _as_rgb("image", image)
    if first.shape != later.shape:
        raise ValueError(
            f"image: expected the first image's size {first.shape[1]}x{first.shape[0]} (WxH), "
            f"got {later.shape[1]}x{later.shape[0]}"
        )
    uv0 = np.asarray(uv0, dtype=np.float64)
    guess = np.asarray(guess_uv, dtype=np.float64)
    if uv0.ndim != 2 or uv0.shape[1:] != (2,):
        raise ValueError(f"uv0: expected an (N, 2) array, got shape {uv0.shape}")
    if guess.shape != uv0.shape:
        raise ValueError(f"guess_uv: expected shape {uv0.shape} like uv0, got {guess.shape}")
    if int(max_level) < 0:
        raise ValueError(f"max_level: expected an integer >= 0, got {max_level}")
    h, w = first.shape[:2]
    found = np.zeros(len(uv0), dtype=bool)
    uv = np.full(uv0.shape, np.nan)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (h, w):
            raise ValueError(f"mask: expected shape {(h, w)}, got {mask.shape}")
    gray0 = cv2.cvtColor(first, cv2.COLOR_RGB2GRAY)
    gray1 = cv2.cvtColor(later, cv2.COLOR_RGB2GRAY)
    start = uv0
    if warp is not None:
        H = np.asarray(warp, dtype=np.float64)
        if H.shape != (3, 3) or not np.all(np.isfinite(H)) or abs(np.linalg.det(H)) < 1e-12:
            raise ValueError("warp: expected a finite, invertible (3, 3) homography")
        gray0 = cv2.warpPerspective(gray0, H, (w, h), flags=cv2.INTER_LINEAR)
        start = cv2.perspectiveTransform(uv0.reshape(-1, 1, 2), H).reshape(-1, 2)
    rows = np.flatnonzero(np.all(np.isfinite(start), axis=1) & np.all(np.isfinite(guess), axis=1))
    if rows.size == 0:
        return uv, found
    c = config
    lk = dict(
        winSize=(c.window_size, c.window_size),
        maxLevel=int(max_level),
        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, c.max_iterations, c.epsilon),
        minEigThreshold=c.min_eig_threshold,
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
    )
    a = start[rows].astype(np.float32).reshape(-1, 1, 2)
    b, st1, _ = cv2.calcOpticalFlowPyrLK(
        gray0, gray1, a, guess[rows].astype(np.float32).reshape(-1, 1, 2).copy(), **lk
    )
    back, st2, _ = cv2.calcOpticalFlowPyrLK(gray1, gray0, b, a.copy(), **lk)
    b = b.reshape(-1, 2).astype(np.float64)
    fb = np.linalg.norm(back.reshape(-1, 2) - a.reshape(-1, 2), axis=1)
    ok = (
        (st1.ravel() == 1)
        & (st2.ravel() == 1)
        & np.all(np.isfinite(b), axis=1)
        & (fb <= c.fb_threshold_px)
        & (b[:, 0] >= 0)
        & (b[:, 0] <= w - 1)
        & (b[:, 1] >= 0)
        & (b[:, 1] <= h - 1)
    )
    if mask is not None and ok.any():
        d = c.mask_dilation_px
        grown = mask
        if d > 0 and mask.any():
            kernel = np.ones((2 * d + 1, 2 * d + 1), np.uint8)
            grown = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
        ij = np.rint(b[ok]).astype(int)
        ok[np.flatnonzero(ok)[grown[ij[:, 1], ij[:, 0]]]] = False
    uv[rows[ok]] = b[ok]
    found[rows[ok]] = True
    return uv, found


def _as_rgb(name: str, image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"{name}: expected a uint8 image, got dtype {image.dtype}")
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim == 3 and image.shape[2] in (3, 4):
        return np.ascontiguousarray(image[:, :, :3])
    raise ValueError(f"{name}: expected (H, W), (H, W, 3) or (H, W, 4), got shape {image.shape}")


class FeatureTrackerCore:
    """Stateful LK tracker for one interaction at a time.

    Usage: ``start(image)`` on the first frame, ``step(image, t)`` on each
    following frame, ``tracks()`` for the result so far. ``start`` again begins
    a new interaction with fresh ids (ids keep increasing across interactions).

    Args:
        K: (3, 3) camera intrinsics (for ``FeatureTracks.K`` and depth back-projection).
        config: tracker parameters.
        X_WC: optional (4, 4) pose of the (static) camera, copied into the tracks.
    """

    def __init__(
        self,
        K: np.ndarray,
        *,
        config: TrackerConfig = TrackerConfig(),  # noqa: B008 (frozen dataclass)
        X_WC: np.ndarray | None = None,
    ):
        self._K = as_frozen_array("K", K, shape=(3, 3), finite=True)
        self._config = config
        self._X_WC = None if X_WC is None else as_frozen_array("X_WC", X_WC, shape=(4, 4))
        self._next_id = 0
        self._started = False

    @property
    def started(self) -> bool:
        """True once ``start`` was called."""
        return self._started

    @property
    def num_frames(self) -> int:
        """Frames recorded in the current interaction (0 before ``start``)."""
        return len(self._t) if self._started else 0

    @property
    def last_time(self) -> float:
        """Timestamp of the last recorded frame, seconds (-inf before ``start``)."""
        return self._t[-1] if self._started else -np.inf

    def __deepcopy__(self, memo):
        """A cheap independent copy: recorded frames are read-only and shared."""
        other = object.__new__(FeatureTrackerCore)
        other.__dict__.update(self.__dict__)
        if self._started:
            for name in ("_uv", "_valid", "_colors", "_xyz", "_t"):
                setattr(other, name, list(getattr(self, name)))
            other._pts = self._pts.copy()
            other._arm_distance = self._arm_distance.copy()
            other._alive = self._alive.copy()
        return other

    # ------------------------------------------------------------------ helpers
    def _check(self, name: str, image: np.ndarray) -> np.ndarray:
        rgb = _as_rgb(name, image)
        if self._started and rgb.shape[:2] != self._shape:
            raise ValueError(
                f"{name}: expected an image of {self._shape[1]}x{self._shape[0]} (WxH) like the "
                f"first frame, got {rgb.shape[1]}x{rgb.shape[0]}"
            )
        return rgb

    def _check_mask(self, mask: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
        """The mask grown by ``mask_dilation_px``; notes the distance to the raw mask."""
        self._mask_distance = None
        if mask is None:
            return None
        m = np.asarray(mask)
        if m.shape != shape:
            raise ValueError(f"mask: expected shape {shape}, got {m.shape}")
        m = m.astype(bool)
        self._any_mask = True
        if m.any():
            self._mask_distance = cv2.distanceTransform(
                (~m).astype(np.uint8),
                cv2.DIST_L2,
                5,  # 5x5 mask: 2 ms at 640x480, within 2 %
            )
        d = self._config.mask_dilation_px
        if d > 0 and m.any():
            kernel = np.ones((2 * d + 1, 2 * d + 1), np.uint8)
            m = cv2.dilate(m.astype(np.uint8), kernel).astype(bool)
        return m

    def _check_depth(self, depth: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
        if depth is None:
            return None
        d = np.asarray(depth)
        if d.ndim == 3 and d.shape[2] == 1:
            d = d[:, :, 0]
        if d.shape != shape or not np.issubdtype(d.dtype, np.floating):
            raise ValueError(
                f"depth: expected a float (H, W) = {shape} depth image in metres, "
                f"got shape {d.shape} dtype {d.dtype}"
            )
        return d

    def _record(
        self,
        rgb: np.ndarray,
        t: float,
        pts: np.ndarray,
        alive: np.ndarray,
        depth: np.ndarray | None,
    ) -> None:
        n = pts.shape[0]
        uv = np.full((n, 2), np.nan)
        uv[alive] = pts[alive]
        colors = np.zeros((n, 3), np.uint8)
        xyz = np.full((n, 3), np.nan)
        if alive.any():
            ij = np.rint(pts[alive]).astype(int)
            colors[alive] = rgb[ij[:, 1], ij[:, 0]]
            if depth is not None:
                xyz[alive] = backproject(self._K, pts[alive], depth[ij[:, 1], ij[:, 0]])
            if self._mask_distance is not None:
                near = self._mask_distance[ij[:, 1], ij[:, 0]].astype(np.float64)
                self._arm_distance[alive] = np.minimum(self._arm_distance[alive], near)
        valid = alive.copy()
        for a in (uv, valid, colors, xyz):
            a.setflags(write=False)
        self._uv.append(uv)
        self._valid.append(valid)
        self._colors.append(colors)
        self._xyz.append(xyz)
        self._t.append(float(t))
        self._any_depth = self._any_depth or depth is not None

    # ------------------------------------------------------------------ API
    def start(
        self,
        image: np.ndarray,
        *,
        t: float = 0.0,
        mask: np.ndarray | None = None,
        depth: np.ndarray | None = None,
    ) -> int:
        """Begins an interaction: detects features in ``image`` outside ``mask``.

        Args:
            image: (H, W, 3) RGB, (H, W, 4) RGBA or (H, W) grey uint8 image.
            t: timestamp of the frame, seconds.
            mask: optional (H, W) bool, True where features must not be (the arm).
            depth: optional (H, W) float depth image, metres.

        Returns:
            The number of features detected.

        Raises:
            ValueError: for a wrong image dtype/shape or a mask/depth of another size.
        """
        self._started = False
        rgb = self._check("image", image)
        shape = rgb.shape[:2]
        self._any_mask = False
        m = self._check_mask(mask, shape)
        d = self._check_depth(depth, shape)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        c = self._config
        detect_mask = None
        if m is not None:
            r = int(c.detect_margin_px)
            keep_off = m
            if r > 0 and m.any():
                disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
                keep_off = cv2.dilate(m.astype(np.uint8), disk).astype(bool)
            detect_mask = (~keep_off).astype(np.uint8) * 255
        corners = cv2.goodFeaturesToTrack(
            gray,
            maxCorners=c.max_features,
            qualityLevel=c.quality_level,
            minDistance=c.min_distance_px,
            mask=detect_mask,
            blockSize=c.block_size,
        )
        pts = np.zeros((0, 2)) if corners is None else corners.reshape(-1, 2).astype(np.float64)
        self._shape = shape
        self._ids = np.arange(self._next_id, self._next_id + pts.shape[0], dtype=np.int64)
        self._next_id += pts.shape[0]
        self._pts = pts
        self._alive = np.ones(pts.shape[0], dtype=bool)
        gray.setflags(write=False)
        self._gray = gray
        self._anchor_gray = gray
        self._anchor_pts = pts.copy()
        self._uv, self._valid, self._colors, self._xyz, self._t = [], [], [], [], []
        self._any_depth = False
        self._arm_distance = np.full(pts.shape[0], np.inf)
        self._first_image = rgb.copy()
        self._first_image.setflags(write=False)
        self._started = True
        self._record(rgb, t, pts, self._alive, d)
        return int(pts.shape[0])

    def step(
        self,
        image: np.ndarray,
        t: float,
        *,
        mask: np.ndarray | None = None,
        depth: np.ndarray | None = None,
    ) -> int:
        """Tracks the live features into ``image``.

        Args:
            image: the next frame (same size and kind as in ``start``).
            t: its timestamp, seconds, later than the previous frame's.
            mask: optional (H, W) bool, True where features are dropped (the arm).
            depth: optional (H, W) float depth image, metres.

        Returns:
            The number of features still alive.

        Raises:
            ValueError: before ``start``, for a wrong image, or a timestamp not
                after the previous one.
        """
        if not self._started:
            raise ValueError("step: call start(image) first")
        rgb = self._check("image", image)
        if not np.isfinite(t) or t <= self._t[-1]:
            raise ValueError(f"t: expected a time after {self._t[-1]} s, got {t}")
        m = self._check_mask(mask, self._shape)
        d = self._check_depth(depth, self._shape)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        live = np.flatnonzero(self._alive)
        if live.size:
            c = self._config
            lk = dict(
                winSize=(c.window_size, c.window_size),
                maxLevel=c.pyramid_levels,
                criteria=(
                    cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT,
                    c.max_iterations,
                    c.epsilon,
                ),
                minEigThreshold=c.min_eig_threshold,
            )
            p0 = self._pts[live].astype(np.float32).reshape(-1, 1, 2)
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(self._gray, gray, p0, None, **lk)
            p0b, st2, _ = cv2.calcOpticalFlowPyrLK(gray, self._gray, p1, None, **lk)
            p1 = p1.reshape(-1, 2).astype(np.float64)
            fb = np.linalg.norm(p0b.reshape(-1, 2) - p0.reshape(-1, 2), axis=1)
            h, w = self._shape
            ok = (
                (st1.ravel() == 1)
                & (st2.ravel() == 1)
                & (fb <= c.fb_threshold_px)
                & np.all(np.isfinite(p1), axis=1)
                & (p1[:, 0] >= 0)
                & (p1[:, 0] <= w - 1)
                & (p1[:, 1] >= 0)
                & (p1[:, 1] <= h - 1)
            )
            if m is not None and ok.any():
                ij = np.rint(p1[ok]).astype(int)
                inside = m[ij[:, 1], ij[:, 0]]
                idx = np.flatnonzero(ok)
                ok[idx[inside]] = False
            if c.anchor_max_px > 0 and ok.any():
                p1[ok] = self._anchor_refine(gray, live[ok], p1[ok], lk)
            self._pts[live[ok]] = p1[ok]
            self._alive[live[~ok]] = False
        gray.setflags(write=False)
        self._gray = gray
        self._record(rgb, t, self._pts, self._alive, d)
        return int(self._alive.sum())

    def _anchor_refine(self, gray, rows, p1, lk) -> np.ndarray:
        """Drift correction of features ``rows`` at ``p1`` against their first appearance."""
        c = self._config
        h, w = self._shape
        a0 = self._anchor_pts[rows].astype(np.float32).reshape(-1, 1, 2)
        guess = p1.astype(np.float32).reshape(-1, 1, 2)
        near = dict(lk, maxLevel=min(1, c.pyramid_levels), flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        pa, st1, _ = cv2.calcOpticalFlowPyrLK(self._anchor_gray, gray, a0, guess.copy(), **near)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(gray, self._anchor_gray, pa, a0.copy(), **near)
        pa = pa.reshape(-1, 2).astype(np.float64)
        fb = np.linalg.norm(back.reshape(-1, 2) - a0.reshape(-1, 2), axis=1)
        shift = np.linalg.norm(pa - p1, axis=1)
        good = (
            (st1.ravel() == 1)
            & (st2.ravel() == 1)
            & np.all(np.isfinite(pa), axis=1)
            & (fb <= c.fb_threshold_px)
            & (shift <= c.anchor_max_px)
            & (pa[:, 0] >= 0)
            & (pa[:, 0] <= w - 1)
            & (pa[:, 1] >= 0)
            & (pa[:, 1] <= h - 1)
        )
        out = p1.copy()
        out[good] = pa[good]
        return out

    def tracks(self) -> FeatureTracks:
        """The tracks of the current interaction so far.

        Raises:
            ValueError: before ``start``.
        """
        if not self._started:
            raise ValueError("tracks: call start(image) first")
        h, w = self._shape
        n = self._ids.shape[0]
        stack = lambda frames, tail: (  # noqa: E731
            np.stack(frames, axis=1) if n else np.zeros((0, len(frames)) + tail)
        )
        return FeatureTracks(
            ids=self._ids,
            uv=stack(self._uv, (2,)),
            valid=stack(self._valid, ()).astype(bool),
            colors=stack(self._colors, (3,)).astype(np.uint8),
            t=np.array(self._t),
            K=self._K,
            image_size=(w, h),
            xyz=stack(self._xyz, (3,)) if self._any_depth else None,
            first_image=self._first_image,
            X_WC=self._X_WC,
            arm_distance_px=self._arm_distance.copy() if self._any_mask else None,
        )
