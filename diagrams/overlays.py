"""Overlay images like the thesis's figures: features coloured by body, joint axes drawn.

Pure drawing with OpenCV on RGB uint8 images. Points and axes are projected with the
pinhole model of :mod:`perception.camera_geometry`; a model in the camera frame is drawn
with ``X_WC`` = identity.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from perception.camera_geometry import project
from perception.evidence import FeatureTracks, KinematicModel

__all__ = [
    "body_color",
    "draw_axes",
    "draw_features",
    "save_interaction_overlays",
    "save_png",
]

_PALETTE = np.array(
    [
        [230, 25, 75],
        [60, 180, 75],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
        [250, 190, 190],
        [0, 128, 128],
        [170, 110, 40],
        [128, 0, 0],
    ],
    dtype=np.uint8,
)
_DISCARDED = (128, 128, 128)


def body_color(body: int) -> tuple[int, int, int]:
    """The RGB color of a body id in every overlay (grey for -1, discarded)."""
    if body < 0:
        return _DISCARDED
    return tuple(int(c) for c in _PALETTE[int(body) % len(_PALETTE)])


def _check_image(image) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image: expected an (H, W, 3) uint8 RGB image, got {image.shape}")
    return np.ascontiguousarray(image.copy())


def draw_features(image, uv, labels, *, radius: int = 2) -> np.ndarray:
    """Draws features as dots coloured by body.

    Args:
        image: (H, W, 3) uint8 RGB.
        uv: (N, 2) pixels (NaN rows are skipped).
        labels: (N,) body ids, -1 discarded (grey).
        radius: dot radius, pixels.

    Returns:
        A new image.

    Raises:
        ValueError: malformed image, or uv/labels of different lengths.
    """
    out = _check_image(image)
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    if len(uv) != len(labels):
        raise ValueError(f"labels: expected {len(uv)} labels (one per uv), got {len(labels)}")
    for (u, v), b in zip(uv, labels, strict=True):
        if np.isfinite(u) and np.isfinite(v):
            cv2.circle(out, (int(round(u)), int(round(v))), radius, body_color(int(b)), -1)
    return out


def draw_axes(image, model: KinematicModel, K, X_WC=None, *, length: float = 0.15) -> np.ndarray:
    """Draws the model's revolute axes (lines through their point) and prismatic axes
    (arrows from the child's centroid).

    Args:
        image: (H, W, 3) uint8 RGB.
        model: the kinematic model.
        K: (3, 3) intrinsics.
        X_WC: (4, 4) camera pose in the model's frame (None: the model is in the camera
            frame).
        length: drawn axis length, m (scaled by the body size for monocular models).

    Returns:
        A new image.
    """
    out = _check_image(image)
    X = np.eye(4) if X_WC is None else np.asarray(X_WC, dtype=float)
    h, w = out.shape[:2]
    for j in model.joints:
        if j.type not in ("revolute", "prismatic") or not np.all(np.isfinite(j.axis)):
            continue
        try:
            child = model.body(j.child)
        except ValueError:
            continue
        centre = child.points.mean(axis=0) if len(child.points) else np.zeros(3)
        if j.type == "revolute" and np.all(np.isfinite(j.point)):
            # The axis point closest to the child's centroid, so the line is on screen.
            p = j.point + ((centre - j.point) @ j.axis) * j.axis
            a, b = p - length / 2 * j.axis, p + length / 2 * j.axis
        else:
            a, b = centre, centre + length * j.axis
        uv = project(K, X, np.stack([a, b]))
        if not np.all(np.isfinite(uv)) or np.abs(uv).max() > 10 * (w + h):
            continue
        pa, pb = (tuple(int(round(c)) for c in q) for q in uv)
        color = body_color(j.child)
        if j.type == "revolute":
            cv2.line(out, pa, pb, (255, 255, 0), 3)
            cv2.line(out, pa, pb, color, 1)
        else:
            cv2.arrowedLine(out, pa, pb, (255, 255, 0), 3, tipLength=0.2)
            cv2.arrowedLine(out, pa, pb, color, 1, tipLength=0.2)
        label = f"{j.type[0].upper()} {j.parent}-{j.child}"
        cv2.putText(out, label, pb, cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
    return out


def save_png(path: str | Path, image) -> Path:
    """Writes an RGB image as PNG.

    Raises:
        OSError: the file cannot be written.
    """
    path = Path(path)
    rgb = _check_image(image)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"cannot write {path}")
    return path


def _last_uv(tracks: FeatureTracks) -> np.ndarray:
    uv = np.full((tracks.num_features, 2), np.nan)
    if tracks.num_frames == 0:
        return uv
    valid = tracks.valid
    last = tracks.num_frames - 1 - np.argmax(valid[:, ::-1], axis=1)
    has = valid.any(axis=1)
    uv[has] = tracks.uv[np.flatnonzero(has), last[has]]
    return uv


def _first_uv(tracks: FeatureTracks) -> np.ndarray:
    uv = np.full((tracks.num_features, 2), np.nan)
    if tracks.num_frames == 0:
        return uv
    first = np.argmax(tracks.valid, axis=1)
    has = tracks.valid.any(axis=1)
    uv[has] = tracks.uv[np.flatnonzero(has), first[has]]
    return uv


def save_interaction_overlays(
    folder: str | Path,
    prefix: str,
    *,
    tracks: FeatureTracks,
    labels,
    model: KinematicModel | None,
    before=None,
    after=None,
    X_WC=None,
) -> list[str]:
    """Writes ``<prefix>_before.png`` (features at their first position, coloured by body)
    and ``<prefix>_after.png`` (at their last position, with the model's joint axes).

    Args:
        folder: the output folder.
        prefix: file name prefix.
        tracks: the interaction's tracks.
        labels: (N,) body id per feature, -1 discarded.
        model: the model whose axes to draw (None: none).
        before, after: (H, W, 3) uint8 images of the first and last frame (None: the
            tracks' first image, else black).
        X_WC: the camera pose in the model's frame (None: camera frame).

    Returns:
        The file names written.

    Raises:
        OSError: a file cannot be written.
    """
    folder = Path(folder)
    width, height = tracks.image_size
    blank = np.zeros((height, width, 3), np.uint8)
    if before is None:
        before = tracks.first_image if tracks.first_image is not None else blank
    if after is None:
        after = before
    names = []
    img = draw_features(before, _first_uv(tracks), labels)
    names.append(save_png(folder / f"{prefix}_before.png", img).name)
    img = draw_features(after, _last_uv(tracks), labels)
    if model is not None and model.ok:
        img = draw_axes(img, model, tracks.K, X_WC)
    names.append(save_png(folder / f"{prefix}_after.png", img).name)
    return names
