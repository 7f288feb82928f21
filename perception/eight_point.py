"""Batched normalized 8-point algorithm and epipolar residuals (thesis appendix A).

The fundamental matrix ``F`` relates two views of points on one rigid body:
``x2^T F x1 = 0`` for homogeneous pixel coordinates ``x1`` (first view) and
``x2`` (second view). The normalized 8-point algorithm (Hartley 1997):

1. normalize each view's points: translate their centroid to the origin and
   scale so that their mean distance from it is sqrt(2);
2. stack one linear equation ``x2^T F x1 = 0`` per correspondence and take the
   (least-squares) null vector of the stacked matrix;
3. enforce rank 2 by zeroing the smallest singular value;
4. undo the normalization: ``F = T2^T F_n T1``.

Everything here works on many minimal samples at once (J-Linkage draws up to
hundreds of thousands of them). For exactly 8 correspondences the null vector
is found by fixing ``f_9 = 1`` and solving the 8x8 linear system with batched
LU (about 10x faster than the eigen-decomposition of the 9x9 normal matrix);
samples where that system is (nearly) singular fall back to the eigenvector of
the smallest eigenvalue of the 9x9 normal matrix. For more than 8
correspondences the normal matrix is always used.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "algebraic_residuals",
    "eight_point",
    "normalize_points",
    "sampson_distances",
    "sampson_inliers",
]

#: Solutions of the f_9 = 1 system with a larger norm are recomputed with eigh.
_MAX_SOLUTION_NORM = 1e6


def _check_points(name: str, x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim < 2 or x.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., K, 2) pixel positions, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: expected finite pixel positions, got NaN or infinity")
    return x


def normalize_points(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hartley normalization of batches of 2-D points.

    Args:
        x: (..., K, 2) pixel positions.

    Returns:
        ``(x_n, T)``: (..., K, 2) normalized points (centroid at the origin,
        mean distance sqrt(2)) and (..., 3, 3) the similarity transforms with
        ``[x_n, 1]^T = T [x, 1]^T``. Degenerate sets (all points equal) get
        scale 1.
    """
    x = _check_points("x", x)
    centroid = x.mean(axis=-2, keepdims=True)
    centred = x - centroid
    mean_dist = np.sqrt((centred**2).sum(axis=-1)).mean(axis=-1)
    scale = np.where(mean_dist > 1e-12, np.sqrt(2.0) / np.maximum(mean_dist, 1e-12), 1.0)
    x_n = centred * scale[..., None, None]
    T = np.zeros(x.shape[:-2] + (3, 3))
    T[..., 0, 0] = scale
    T[..., 1, 1] = scale
    T[..., 0, 2] = -scale * centroid[..., 0, 0]
    T[..., 1, 2] = -scale * centroid[..., 0, 1]
    T[..., 2, 2] = 1.0
    return x_n, T


def _design(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(..., K, 9) rows of the linear system x2^T F x1 = 0 in row-major f."""
    u1, v1 = x1[..., 0], x1[..., 1]
    u2, v2 = x2[..., 0], x2[..., 1]
    one = np.ones_like(u1)
    return np.stack([u2 * u1, u2 * v1, u2, v2 * u1, v2 * v1, v2, u1, v1, one], axis=-1)


def _null_vectors_eigh(A: np.ndarray) -> np.ndarray:
    AtA = np.einsum("...ki,...kj->...ij", A, A)
    _, vecs = np.linalg.eigh(AtA)
    return vecs[..., :, 0]


def eight_point(x1: np.ndarray, x2: np.ndarray, *, enforce_rank2: bool = True) -> np.ndarray:
    """Fundamental matrices of many correspondence sets by the normalized 8-point algorithm.

    Args:
        x1: (M, K, 2) or (K, 2) pixel positions in the first view, K >= 8.
        x2: same shape, the corresponding positions in the second view.
        enforce_rank2: zero the smallest singular value of each F (the
            algorithm's step 3); False leaves the linear solution.

    Returns:
        (M, 3, 3) (or (3, 3) for unbatched input) fundamental matrices with
        ``x2^T F x1 ~ 0``, each scaled to unit Frobenius norm.

    Raises:
        ValueError: if the shapes differ, K < 8, or a position is not finite.
    """
    x1 = _check_points("x1", x1)
    x2 = _check_points("x2", x2)
    if x1.shape != x2.shape:
        raise ValueError(f"x2: expected the shape of x1 {x1.shape}, got {x2.shape}")
    single = x1.ndim == 2
    if single:
        x1, x2 = x1[None], x2[None]
    if x1.ndim != 3:
        raise ValueError(f"x1: expected shape (M, K, 2) or (K, 2), got {x1.shape}")
    k = x1.shape[1]
    if k < 8:
        raise ValueError(f"x1: the 8-point algorithm needs K >= 8 correspondences, got {k}")
    n1, T1 = normalize_points(x1)
    n2, T2 = normalize_points(x2)
    A = _design(n1, n2)
    if k == 8:
        f = np.ones(A.shape[:1] + (9,))
        # Exactly singular systems (repeated points) would make the batched
        # solve raise: find them with the (cheap, batched LU) determinant.
        det = np.linalg.det(A[:, :, :8])
        bad = ~(np.isfinite(det) & (det != 0.0))
        good = ~bad
        f[good, :8] = np.linalg.solve(A[good, :, :8], -A[good, :, 8:])[..., 0]
        bad |= ~np.all(np.isfinite(f), axis=1) | (np.abs(f).max(axis=1) > _MAX_SOLUTION_NORM)
        if np.any(bad):
            f[bad] = _null_vectors_eigh(A[bad])
    else:
        f = _null_vectors_eigh(A)
    F = f.reshape(-1, 3, 3)
    if enforce_rank2:
        U, S, Vt = np.linalg.svd(F)
        S[:, 2] = 0.0
        F = np.einsum("mij,mj,mjk->mik", U, S, Vt)
    F = np.einsum("mji,mjk,mkl->mil", T2, F, T1)  # T2^T F T1
    F /= np.linalg.norm(F, axis=(1, 2), keepdims=True)
    return F[0] if single else F


def _lifted(x: np.ndarray) -> np.ndarray:
    """(N, 3) homogeneous points."""
    return np.concatenate([x, np.ones((x.shape[0], 1))], axis=1)


def _point_matrices(x1: np.ndarray, x2: np.ndarray, dtype):
    """The (9, N) point matrices of ``_sampson_terms`` in a common normalized frame.

    Both views are mapped by one similarity ``T`` (centroid of all points to
    the origin, mean distance sqrt(2)), so that every entry is O(1) and float32
    GEMMs lose nothing; distances in that frame are ``scale`` times the pixel
    distances.
    """
    both = np.concatenate([x1, x2], axis=0)
    centre = both.mean(axis=0)
    spread = np.sqrt(((both - centre) ** 2).sum(axis=1)).mean()
    scale = np.sqrt(2.0) / spread if spread > 1e-12 else 1.0
    T = np.array([[scale, 0, -scale * centre[0]], [0, scale, -scale * centre[1]], [0, 0, 1.0]])
    h1 = _lifted((x1 - centre) * scale)
    h2 = _lifted((x2 - centre) * scale)
    z = np.einsum("ni,nj->ijn", h2, h1).reshape(9, -1).astype(dtype)  # vec(x2 x1^T)
    q1 = np.einsum("ni,nj->ijn", h1, h1).reshape(9, -1).astype(dtype)
    q2 = np.einsum("ni,nj->ijn", h2, h2).reshape(9, -1).astype(dtype)
    return T, scale, z, q1, q2


def _sampson_terms(F: np.ndarray, T: np.ndarray, z, q1, q2, dtype):
    """Numerator and denominator of the squared Sampson distance, (M, N) each.

    Both are bilinear in the hypothesis and the point, so each is one GEMM of
    an (M, 9) hypothesis matrix with a (9, N) point matrix:

    * ``x2^T F x1 = vec(F) . vec(x2 x1^T)``;
    * ``(F x1)_r^2 = vec(F_r F_r^T) . vec(x1 x1^T)`` for the rows ``F_r`` and
      ``(F^T x2)_c^2 = vec(G_c G_c^T) . vec(x2 x2^T)`` for the columns ``G_c``.

    ``F`` is first expressed in the normalized frame: ``T^-T F T^-1``.
    """
    Tinv = np.linalg.inv(T)
    F = np.einsum("ji,mjk,kl->mil", Tinv, F, Tinv)
    F /= np.linalg.norm(F, axis=(1, 2), keepdims=True)
    m = F.shape[0]
    rows = np.einsum("mri,mrj->mij", F[:, :2, :], F[:, :2, :]).reshape(m, 9).astype(dtype)
    cols = np.einsum("mic,mjc->mij", F[:, :, :2], F[:, :, :2]).reshape(m, 9).astype(dtype)
    num = F.reshape(m, 9).astype(dtype) @ z
    den = rows @ q1
    den += cols @ q2
    return num, den


def algebraic_residuals(
    F: np.ndarray, x1: np.ndarray, x2: np.ndarray, *, dtype=np.float32
) -> np.ndarray:
    """|x2^T F x1| of every point under every hypothesis.

    Args:
        F: (M, 3, 3) fundamental matrices.
        x1, x2: (N, 2) pixel positions in the two views.
        dtype: output dtype.

    Returns:
        (M, N) algebraic residuals.
    """
    F, x1, x2 = _check_residual_args(F, x1, x2)
    z = np.einsum("ni,nj->ijn", _lifted(x2), _lifted(x1)).reshape(9, -1)
    return np.abs(F.reshape(-1, 9) @ z).astype(dtype)


def sampson_distances(
    F: np.ndarray, x1: np.ndarray, x2: np.ndarray, *, dtype=np.float32, chunk: int = 4096
) -> np.ndarray:
    """First-order geometric (Sampson) distance of every point to every hypothesis.

    ``d = |x2^T F x1| / sqrt((F x1)_1^2 + (F x1)_2^2 + (F^T x2)_1^2 + (F^T x2)_2^2)``,
    in pixels: approximately the distance the correspondence must move to
    satisfy the epipolar constraint. The bilinear terms are computed in float64
    by GEMMs (see ``_sampson_terms``); only the result is stored as ``dtype``.

    Args:
        F: (M, 3, 3) fundamental matrices (or one (3, 3)).
        x1, x2: (N, 2) pixel positions of N points in the two views.
        dtype: output dtype (float32 by default: residuals are compared with
            thresholds of about a pixel, far above its rounding).
        chunk: hypotheses per vectorized block (bounds the memory to about
            ``chunk * N * 24`` bytes).

    Returns:
        (M, N) distances in pixels; (N,) for a single F. A hypothesis that is
        zero on a point's epipolar terms gives ``inf``.

    Raises:
        ValueError: for mismatched shapes or non-finite positions.
    """
    single = np.ndim(F) == 2
    F, x1, x2 = _check_residual_args(F, x1, x2)
    if int(chunk) < 1:
        raise ValueError(f"chunk: expected >= 1, got {chunk}")
    out = np.empty((F.shape[0], x1.shape[0]), dtype=dtype)
    T, scale, z, q1, q2 = _point_matrices(x1, x2, dtype)
    for start in range(0, F.shape[0], int(chunk)):
        num, den = _sampson_terms(F[start : start + int(chunk)], T, z, q1, q2, dtype)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.abs(num) / (np.sqrt(den) * scale)
        d[~np.isfinite(d)] = np.inf
        out[start : start + num.shape[0]] = d
    return out[0] if single else out


def sampson_inliers(
    F: np.ndarray, x1: np.ndarray, x2: np.ndarray, threshold: float, *, chunk: int = 4096
) -> np.ndarray:
    """Which points each hypothesis explains: Sampson distance <= ``threshold``.

    Equivalent to ``sampson_distances(F, x1, x2) <= threshold`` but compares
    ``num^2 <= threshold^2 den`` without the square root and division.

    Args:
        F: (M, 3, 3) fundamental matrices.
        x1, x2: (N, 2) pixel positions in the two views.
        threshold: the inlier threshold, pixels (> 0).
        chunk: hypotheses per vectorized block.

    Returns:
        (M, N) bool.

    Raises:
        ValueError: for mismatched shapes, non-finite positions or a
            non-positive threshold.
    """
    F, x1, x2 = _check_residual_args(F, x1, x2)
    threshold = float(threshold)
    if not np.isfinite(threshold) or threshold <= 0:
        raise ValueError(f"threshold: expected a positive number of pixels, got {threshold}")
    if int(chunk) < 1:
        raise ValueError(f"chunk: expected >= 1, got {chunk}")
    out = np.empty((F.shape[0], x1.shape[0]), dtype=bool)
    T, scale, z, q1, q2 = _point_matrices(x1, x2, np.float32)
    t2 = (threshold * scale) ** 2
    for start in range(0, F.shape[0], int(chunk)):
        num, den = _sampson_terms(F[start : start + int(chunk)], T, z, q1, q2, np.float32)
        np.multiply(num, num, out=num)
        den *= t2
        np.less_equal(num, den, out=out[start : start + num.shape[0]])
        out[start : start + num.shape[0]] &= den > 0
    return out


def _check_residual_args(F, x1, x2):
    F = np.asarray(F, dtype=np.float64)
    if F.ndim == 2:
        F = F[None]
    if F.ndim != 3 or F.shape[1:] != (3, 3):
        raise ValueError(f"F: expected shape (M, 3, 3), got {F.shape}")
    x1 = _check_points("x1", x1)
    x2 = _check_points("x2", x2)
    if x1.ndim != 2 or x1.shape != x2.shape:
        raise ValueError(f"x1, x2: expected equal (N, 2) shapes, got {x1.shape} and {x2.shape}")
    return F, x1, x2
