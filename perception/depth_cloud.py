"""World point clouds from a depth image: what the fingertip must clear.

A static camera's depth image, back-projected with its intrinsics and pose, gives the
surfaces in front of it; the points above the table inside a workspace box are the
objects. Where the robot's own arm hides a surface (its pixels are known from the
rendered label image), the depth last seen there without the arm stands in
(:func:`fill_hidden`): an arm parked in front of a door's top edge would otherwise hide
the very part an approach must rise over. :func:`voxel_thin` keeps one point per voxel.

Used by the exploring loop (:class:`diagrams.interactive_perception.InteractivePerception`)
and by the one-diagram manipulation (:class:`systems.clearance_cloud.ClearanceCloud`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["depth_points_W", "fill_hidden", "in_workspace", "voxel_thin"]


def depth_points_W(depth: np.ndarray, K: np.ndarray, X_WC: np.ndarray) -> np.ndarray:
    """World points of the finite, positive pixels of a depth image.

    Args:
        depth: (H, W) depth along the optical axis, m (NaN, inf or <= 0: no return).
        K: (3, 3) pinhole intrinsics.
        X_WC: (4, 4) pose of the camera in the world.

    Returns:
        (M, 3) world points, m, in row-major pixel order.

    Raises:
        ValueError: a depth image that is not 2-D, or K / X_WC of the wrong shape.
    """
    depth = np.asarray(depth, dtype=float)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.ndim != 2:
        raise ValueError(f"depth: expected an (H, W) image, got shape {depth.shape}")
    K = np.asarray(K, dtype=float)
    X_WC = np.asarray(X_WC, dtype=float)
    if K.shape != (3, 3) or X_WC.shape != (4, 4):
        raise ValueError(f"K, X_WC: expected (3, 3) and (4, 4), got {K.shape}, {X_WC.shape}")
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(depth) & (depth > 0)
    z = depth[ok]
    x = (u[ok] - K[0, 2]) / K[0, 0] * z
    y = (v[ok] - K[1, 2]) / K[1, 1] * z
    p_C = np.stack([x, y, z], axis=1)
    return p_C @ X_WC[:3, :3].T + X_WC[:3, 3]


def in_workspace(p_W: np.ndarray, lo, hi, min_height: float) -> np.ndarray:
    """(N,) whether each world point is finite, higher than ``min_height`` and in the box
    ``lo``..``hi`` (world, m)."""
    p_W = np.asarray(p_W, dtype=float).reshape(-1, 3)
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    finite = np.isfinite(p_W).all(axis=1)
    with np.errstate(invalid="ignore"):
        return (
            finite
            & (p_W[:, 2] > min_height)
            & np.all(p_W >= lo, axis=1)
            & np.all(p_W <= hi, axis=1)
        )


def fill_hidden(
    depth: np.ndarray, hidden: np.ndarray, seen: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """The depth with the ``hidden`` pixels (the arm) taken from ``seen``, and ``seen``
    updated with every pixel visible now.

    Args:
        depth: (H, W) depth now, m.
        hidden: (H, W) bool, True where the arm hides the scene.
        seen: (H, W) the depth last seen at each pixel without the arm (NaN: never), or
            None (nothing seen yet, or another image size).

    Returns:
        ``(filled, seen)``: hidden pixels never seen without the arm are NaN in
        ``filled``; ``seen`` is a new array.

    Raises:
        ValueError: ``hidden`` of another shape than ``depth``.
    """
    depth = np.asarray(depth, dtype=float)
    hidden = np.asarray(hidden, dtype=bool)
    if hidden.shape != depth.shape:
        raise ValueError(f"hidden: expected shape {depth.shape} like depth, got {hidden.shape}")
    if seen is None or np.shape(seen) != depth.shape:
        seen = np.full(depth.shape, np.nan)
    seen = np.where(hidden, seen, depth)
    return np.where(hidden, seen, depth), seen


def voxel_thin(points_W, voxel: float) -> np.ndarray:
    """One point per occupied voxel (the first one found in it), in input order.

    Args:
        points_W: (N, 3) finite points, m.
        voxel: the voxel edge, m (> 0).

    Returns:
        (M, 3) points, M <= N.

    Raises:
        ValueError: bad points or voxel size.
    """
    points = np.asarray(points_W, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(points)):
        raise ValueError("points_W: expected finite (N, 3) points")
    if not (np.isfinite(voxel) and voxel > 0):
        raise ValueError(f"voxel: expected a positive size in m, got {voxel}")
    if len(points) == 0:
        return points
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]
