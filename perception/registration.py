"""Closed-form point-cloud registration (thesis section 9.2.1).

The pose of a rigid body between two frames is the rigid transform that best maps
its feature positions in one frame onto those in the other, in the least-squares
sense. The closed form (Arun et al. 1987, Umeyama 1991; "Kabsch") takes the SVD of
the cross-covariance of the centred point sets; a reflection (``det R = -1``) is
turned into the nearest rotation by flipping the sign of the smallest singular
direction.

Three non-collinear points determine a rigid transform; the thesis asks for at
least six for a reliable estimate from noisy features, which is the default of
:func:`register_trajectories` (``min_points=6``).

Functions:

* :func:`kabsch` - weighted least-squares ``Q ~ s R P + t`` (scale optional).
* :func:`robust_kabsch` - RANSAC over minimal triples, refit on the inliers.
* :func:`register_trajectories` - per-frame pose of a body's point trajectories
  relative to its first (or any reference) frame, NaN where too few points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "RobustKabschResult",
    "kabsch",
    "kabsch_similarity",
    "register_trajectories",
    "robust_kabsch",
    "to_transform",
]

#: Relative size of the second singular value of the centred points below which
#: they count as collinear (degenerate for registration).
_COLLINEAR_TOL = 1e-6


def to_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Returns the 4x4 homogeneous transform of rotation ``R`` (3x3) and translation ``t`` (3,)."""
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = t
    return X


def _check_pair(P, Q, weights, min_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    P = np.asarray(P, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"P: expected shape (M, 3), got {P.shape}")
    if Q.shape != P.shape:
        raise ValueError(f"Q: expected the shape of P {P.shape}, got {Q.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("P: expected finite values, got NaN or infinity")
    if not np.all(np.isfinite(Q)):
        raise ValueError("Q: expected finite values, got NaN or infinity")
    if P.shape[0] < min_points:
        raise ValueError(f"P: expected at least {min_points} points, got {P.shape[0]}")
    if weights is None:
        w = np.ones(P.shape[0])
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (P.shape[0],):
            raise ValueError(f"weights: expected shape ({P.shape[0]},), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("weights: expected finite non-negative values")
        if np.count_nonzero(w > 0) < min_points:
            raise ValueError(
                f"weights: expected at least {min_points} positive weights, "
                f"got {np.count_nonzero(w > 0)}"
            )
    return P, Q, w


def _solve(P: np.ndarray, Q: np.ndarray, w: np.ndarray, with_scale: bool):
    """Weighted Umeyama; returns (s, R, t) or raises ValueError when degenerate."""
    w = w / w.sum()
    mu_p = w @ P
    mu_q = w @ Q
    Pc = P - mu_p
    Qc = Q - mu_q
    # Degeneracy: the source points must span at least a line's worth more (a plane).
    sv = np.linalg.svd(Pc * np.sqrt(w)[:, None], compute_uv=False)
    if sv[0] <= 0 or sv[1] <= _COLLINEAR_TOL * max(sv[0], 1e-300):
        raise ValueError(
            "P: the points are collinear or coincident (singular values "
            f"{np.array2string(sv, precision=3)}); a rotation needs 3 non-collinear points"
        )
    H = (Pc * w[:, None]).T @ Qc  # 3x3 cross-covariance, sum w p q^T
    U, S, Vt = np.linalg.svd(H)
    D = np.eye(3)
    if np.linalg.det(Vt.T @ U.T) < 0:  # reflection fix
        D[2, 2] = -1.0
    R = Vt.T @ D @ U.T
    if with_scale:
        var_p = float(np.sum(w * np.sum(Pc**2, axis=1)))
        s = float(np.sum(S * np.diag(D)) / var_p)
    else:
        s = 1.0
    t = mu_q - s * R @ mu_p
    return s, R, t


def kabsch(P, Q, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform with ``Q ~ R P + t``.

    Minimizes ``sum_i w_i |R p_i + t - q_i|^2`` in closed form (SVD), with the
    reflection fix so that ``det R = +1`` always. Coplanar points are fine; at
    least 3 non-collinear points are needed (the thesis uses >= 6 for reliability).

    Args:
        P: (M, 3) source points (e.g. the body's points in frame 0), metres.
        Q: (M, 3) target points, the same features in the other frame, metres.
        weights: optional (M,) non-negative weights.

    Returns:
        ``(R, t)``: the (3, 3) rotation and (3,) translation, metres.

    Raises:
        ValueError: on shape mismatch, NaN/inf, fewer than 3 points (or positive
            weights), negative weights, or collinear/coincident points.
    """
    P, Q, w = _check_pair(P, Q, weights, 3)
    _, R, t = _solve(P, Q, w, with_scale=False)
    return R, t


def kabsch_similarity(P, Q, weights=None) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity transform with ``Q ~ s R P + t`` (Umeyama 1991).

    Args:
        P: (M, 3) source points.
        Q: (M, 3) target points.
        weights: optional (M,) non-negative weights.

    Returns:
        ``(s, R, t)``: the scale (> 0), (3, 3) rotation and (3,) translation.

    Raises:
        ValueError: as :func:`kabsch`.
    """
    P, Q, w = _check_pair(P, Q, weights, 3)
    return _solve(P, Q, w, with_scale=True)


@dataclass(frozen=True, kw_only=True)
class RobustKabschResult:
    """The result of :func:`robust_kabsch`.

    Fields:
        R: (3, 3) rotation.
        t: (3,) translation, metres.
        inliers: (M,) bool, the points within the threshold of the final fit.
        rms: root-mean-square residual of the inliers, metres.
    """

    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray
    rms: float


def robust_kabsch(
    P,
    Q,
    *,
    rng: np.random.Generator,
    threshold: float = 0.01,
    iterations: int = 200,
    min_inliers: int = 6,
) -> RobustKabschResult:
    """Rigid registration robust to outliers: RANSAC over minimal triples, then refit.

    Each iteration draws 3 distinct non-collinear points, solves :func:`kabsch`
    on them and counts the points whose residual ``|R p + t - q|`` is below
    ``threshold``. The hypothesis with most inliers (ties: lower residual sum) is
    refit on its inliers, the inliers are recomputed and refit once more.

    Args:
        P: (M, 3) source points, metres.
        Q: (M, 3) target points, metres.
        rng: the random generator that draws the samples.
        threshold: inlier distance, metres (> 0).
        iterations: number of random triples (>= 1).
        min_inliers: the fewest inliers accepted for the final fit (>= 3).

    Returns:
        A :class:`RobustKabschResult`.

    Raises:
        ValueError: on malformed input (as :func:`kabsch`), non-positive
            ``threshold``, bad ``iterations``/``min_inliers``, or when no
            hypothesis reaches ``min_inliers`` inliers.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    if not np.isfinite(threshold) or threshold <= 0:
        raise ValueError(f"threshold: expected a positive distance in m, got {threshold}")
    if int(iterations) < 1:
        raise ValueError(f"iterations: expected >= 1, got {iterations}")
    if int(min_inliers) < 3:
        raise ValueError(f"min_inliers: expected >= 3, got {min_inliers}")
    P, Q, _ = _check_pair(P, Q, None, max(3, int(min_inliers)))
    m = P.shape[0]
    # Draw all triples at once; vectorized Kabsch over them.
    n_it = int(iterations)
    # Triples with a repeated index are degenerate and discarded by the area test.
    idx = rng.integers(0, m, size=(n_it, 3))
    A = P[idx]  # (n, 3, 3)
    B = Q[idx]
    Ac = A - A.mean(axis=1, keepdims=True)
    Bc = B - B.mean(axis=1, keepdims=True)
    # Collinear triples: small area.
    area = np.linalg.norm(np.cross(Ac[:, 1] - Ac[:, 0], Ac[:, 2] - Ac[:, 0]), axis=1)
    scale = np.max(np.linalg.norm(Ac, axis=2), axis=1) ** 2 + 1e-300
    good = area > 1e-6 * scale
    H = np.einsum("nki,nkj->nij", Ac, Bc)
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2)
    Ut = np.swapaxes(U, 1, 2)
    d = np.sign(np.linalg.det(V @ Ut))
    d[d == 0] = 1.0
    D = np.tile(np.eye(3), (n_it, 1, 1))
    D[:, 2, 2] = d
    Rs = V @ D @ Ut
    ts = B.mean(axis=1) - np.einsum("nij,nj->ni", Rs, A.mean(axis=1))
    res = np.linalg.norm(P[None] @ np.swapaxes(Rs, 1, 2) + ts[:, None, :] - Q[None], axis=2)
    inl = res < threshold
    counts = np.where(good, inl.sum(axis=1), -1)
    cost = np.where(inl, res, threshold).sum(axis=1)
    best_count = counts.max()
    if best_count < min_inliers:
        raise ValueError(
            f"P, Q: no rigid transform explains at least {min_inliers} points within "
            f"{threshold} m (best {max(int(best_count), 0)} of {m})"
        )
    cands = np.flatnonzero(counts == best_count)
    best = cands[np.argmin(cost[cands])]
    mask = inl[best]
    R, t = Rs[best], ts[best]
    for _ in range(2):
        try:
            _, R, t = _solve(P[mask], Q[mask], np.ones(mask.sum()), with_scale=False)
        except ValueError:
            break
        r = np.linalg.norm(P @ R.T + t - Q, axis=1)
        new_mask = r < threshold
        if new_mask.sum() < min_inliers:
            break
        mask = new_mask
    r = np.linalg.norm(P @ R.T + t - Q, axis=1)
    rms = float(np.sqrt(np.mean(r[mask] ** 2)))
    mask = np.array(mask, copy=True)
    return RobustKabschResult(R=R, t=t, inliers=mask, rms=rms)


def register_trajectories(
    trajectories,
    *,
    reference_frame: int = 0,
    min_points: int = 6,
    weights=None,
    robust: bool = False,
    rng: np.random.Generator | None = None,
    threshold: float = 0.01,
    iterations: int = 100,
) -> np.ndarray:
    """Per-frame pose of a body from its features' 3-D trajectories.

    For every frame ``t`` returns ``X[t]`` with ``p_t ~ X[t] @ p_ref`` for the
    features visible in both the reference frame and frame ``t``.

    Args:
        trajectories: (M, T, 3) feature positions, metres, NaN where unknown.
        reference_frame: the frame whose positions are mapped (its pose is identity
            when it has enough points).
        min_points: fewest common points for a pose (>= 3; thesis: 6).
        weights: optional (M,) non-negative per-feature weights (plain fit only).
        robust: if True, use :func:`robust_kabsch` per frame (needs ``rng``).
        rng: random generator for the robust fit.
        threshold: inlier distance for the robust fit, metres.
        iterations: RANSAC iterations per frame for the robust fit.

    Returns:
        (T, 4, 4) poses; all-NaN where fewer than ``min_points`` common points, the
        points are degenerate (collinear), or the robust fit found too few inliers.

    Raises:
        ValueError: on malformed input (shape, inf values, bad reference frame,
            ``min_points`` < 3, ``robust`` without ``rng``, bad weights).
    """
    traj = np.asarray(trajectories, dtype=np.float64)
    if traj.ndim != 3 or traj.shape[2] != 3:
        raise ValueError(f"trajectories: expected shape (M, T, 3), got {traj.shape}")
    if np.any(np.isinf(traj)):
        raise ValueError("trajectories: infinite values are not allowed (use NaN for missing)")
    m, num_t, _ = traj.shape
    if not -num_t <= int(reference_frame) < num_t:
        raise ValueError(
            f"reference_frame: expected an index into {num_t} frames, got {reference_frame}"
        )
    if int(min_points) < 3:
        raise ValueError(f"min_points: expected >= 3, got {min_points}")
    if robust and rng is None:
        raise ValueError("rng: the robust fit needs a numpy.random.Generator, got None")
    if weights is not None:
        w_all = np.asarray(weights, dtype=np.float64)
        if w_all.shape != (m,) or not np.all(np.isfinite(w_all)) or np.any(w_all < 0):
            raise ValueError(f"weights: expected ({m},) finite non-negative values")
    else:
        w_all = np.ones(m)
    ref = traj[:, int(reference_frame)]
    ref_ok = np.all(np.isfinite(ref), axis=1) & (w_all > 0)
    poses = np.full((num_t, 4, 4), np.nan)
    for k in range(num_t):
        ok = ref_ok & np.all(np.isfinite(traj[:, k]), axis=1)
        if ok.sum() < min_points:
            continue
        P, Q = ref[ok], traj[ok, k]
        try:
            if robust:
                res = robust_kabsch(
                    P,
                    Q,
                    rng=rng,
                    threshold=threshold,
                    iterations=iterations,
                    min_inliers=min_points,
                )
                R, t = res.R, res.t
            else:
                _, R, t = _solve(P, Q, w_all[ok], with_scale=False)
        except ValueError:
            continue
        poses[k] = to_transform(R, t)
    return poses
