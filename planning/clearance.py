"""Clearance of the fingertip's transit over the objects (pure geometry, no pydrake).

The push controller's approach moves the fingertip from where the last push left it (often
low, beside the object) to the hover point above the next pre-push point. A joint-space path
between the two sweeps through whatever stands between them: an office door's leaf when the
next push is on its far face. :func:`transit_height` is the height the fingertip must rise to
before it crosses: the highest object point near the straight horizontal path, plus a
clearance.
"""

from __future__ import annotations

import numpy as np

__all__ = ["transit_height"]


def transit_height(
    points_W,
    p_from_W,
    p_to_W,
    *,
    corridor: float,
    clearance: float,
) -> float | None:
    """The lowest height at which the fingertip crosses from ``p_from_W`` to ``p_to_W``
    above the objects.

    Args:
        points_W: (N, 3) points of the objects in the world (e.g. the depth points above
            the table), m; N may be 0.
        p_from_W, p_to_W: (3,) the fingertip's start and goal, m (only x, y are used).
        corridor: points within this horizontal distance of the segment between the two
            count (the fingertip and the wrist above it are this wide), m (> 0).
        clearance: how far above the highest of them the fingertip passes, m (>= 0).

    Returns:
        The height (world z, m), or None when no point lies in the corridor.

    Raises:
        ValueError: bad points or parameters.
    """
    a = np.asarray(p_from_W, dtype=float)
    b = np.asarray(p_to_W, dtype=float)
    if a.shape != (3,) or b.shape != (3,) or not np.all(np.isfinite(np.r_[a, b])):
        raise ValueError(
            f"p_from_W, p_to_W: expected finite 3-vectors, got {p_from_W!r}, {p_to_W!r}"
        )
    if not (np.isfinite(corridor) and corridor > 0):
        raise ValueError(f"corridor: expected a positive width in m, got {corridor}")
    if not (np.isfinite(clearance) and clearance >= 0):
        raise ValueError(f"clearance: expected a height >= 0 in m, got {clearance}")
    points = np.asarray(points_W, dtype=float).reshape(-1, 3) if np.size(points_W) else None
    if points is None:
        return None
    if not np.all(np.isfinite(points)):
        raise ValueError("points_W: expected finite (N, 3) points")
    ab = b[:2] - a[:2]
    length2 = float(ab @ ab)
    rel = points[:, :2] - a[:2]
    s = np.clip(rel @ ab / length2, 0.0, 1.0) if length2 > 0 else np.zeros(len(points))
    distance = np.linalg.norm(rel - s[:, None] * ab, axis=1)
    near = distance <= corridor
    if not np.any(near):
        return None
    return float(points[near, 2].max() + clearance)
