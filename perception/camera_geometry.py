"""Pinhole camera geometry: projection and back-projection onto a plane.

Drake's camera convention: +z forward, +x right, +y down; ``X_WC`` is the
camera's pose in the world, ``K`` its 3x3 intrinsics.
"""

from __future__ import annotations

import numpy as np

from perception.evidence import as_frozen_array

__all__ = ["backproject_to_plane", "project"]


def project(K, X_WC, p_W) -> np.ndarray:
    """Pixels (..., 2) of world points ``p_W`` (..., 3); NaN behind the camera."""
    K = as_frozen_array("K", K, shape=(3, 3), finite=True)
    X_WC = as_frozen_array("X_WC", X_WC, shape=(4, 4), finite=True)
    p_W = np.asarray(p_W, dtype=float)
    if p_W.shape[-1:] != (3,):
        raise ValueError(f"p_W: expected shape (..., 3), got {p_W.shape}")
    X_CW = np.linalg.inv(X_WC)
    p_C = p_W @ X_CW[:3, :3].T + X_CW[:3, 3]
    z = p_C[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p_C @ K.T)[..., :2] / z[..., None]
    return np.where((z > 1e-9)[..., None], uv, np.nan)


def backproject_to_plane(K, X_WC, uv, *, normal_W=(0.0, 0.0, 1.0), offset=0.0) -> np.ndarray:
    """World points (..., 3) where the pixel rays ``uv`` (..., 2) meet a plane.

    The plane is ``normal_W . p = offset`` (default: the table top, z = 0).
    Rays parallel to the plane or meeting it behind the camera give NaN.

    Raises:
        ValueError: for malformed ``K``, ``X_WC`` or ``uv``, or a zero normal.
    """
    K = as_frozen_array("K", K, shape=(3, 3), finite=True)
    X_WC = as_frozen_array("X_WC", X_WC, shape=(4, 4), finite=True)
    uv = np.asarray(uv, dtype=float)
    if uv.shape[-1:] != (2,):
        raise ValueError(f"uv: expected shape (..., 2), got {uv.shape}")
    n = np.asarray(normal_W, dtype=float)
    if n.shape != (3,) or np.linalg.norm(n) < 1e-12:
        raise ValueError(f"normal_W: expected a non-zero 3-vector, got {normal_W}")
    n = n / np.linalg.norm(n)
    rays_C = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1) @ np.linalg.inv(K).T
    rays_W = rays_C @ X_WC[:3, :3].T
    origin = X_WC[:3, 3]
    denom = rays_W @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (offset - origin @ n) / denom
    ok = np.isfinite(s) & (s > 0) & (np.abs(denom) > 1e-12)
    return np.where(ok[..., None], origin + s[..., None] * rays_W, np.nan)
