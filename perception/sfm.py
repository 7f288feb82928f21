"""Monocular shape and motion of one rigid body ("monocular" mode, thesis chapter 8).

The camera is static and the body moves; this is the same problem as a static
body seen by a moving camera (thesis ch. 8, footnote 1), so the body's motion
``X_t`` (``p_t = X_t p_0`` in the camera frame) plays the role of the camera
extrinsics ``[R_t | t_t]`` of classic structure from motion, and the structure is
the body's points in the camera frame of the first frame.

The pipeline (:func:`estimate_monocular_motion`), as in thesis section 8.2:

1. **Key frames** (:func:`select_keyframes`): frame 0, then a new key frame each
   time the mean image motion of the features since the last key frame crosses
   ``keyframe_motion_px``. The thesis gives no value; 5 px is the default: at
   the thesis's 640x480 and a focal length of ~580 px it is 10 times the
   tracking noise (~0.5 px; rendered images track to ~0.2 px), while the recorded
   pushes move a link by only 15-50 px (a fridge door turned 34 degrees: 18 px
   mean): with 10 px (the first choice) such a push gave 3 key frames, and the
   bundle adjustment settled in the depth-relief ambiguity (the door's structure
   1.5 gauge units deep), so the one-dof refinement found no hinge; with 5 px it
   gets 5 and the hinge. On the ten recorded thesis scenes (ground-truth
   segmentation, ``benchmarks/kinematics.py``) monocular structures went from 4 to
   6 of 10. A long push is capped at ``max_keyframes``.
2. **Initialisation** from the essential matrix (OpenCV ``findEssentialMat``
   with RANSAC, ``recoverPose``) between frame 0 and the key frame with the
   most parallax (:func:`rotation_only_residual`) that still shares most
   features with it; triangulation of the inliers. The
   remaining key frames are added by PnP (``solvePnPRansac``) and the remaining
   features triangulated from all initialised key frames (linear DLT).
3. **Bundle adjustment** (appendix C) over the key frames: scipy
   ``least_squares`` (trust-region reflective, Huber loss, sparse Jacobian by
   ``jac_sparsity``), rotations as rotation vectors, key frame 0 fixed at the
   identity. Observations with a large residual are removed and the problem is
   solved again. The gauge is fixed after the fit by scaling the structure to a
   mean depth of 1 (so bodies at similar depths get similar scales, which keeps
   the relative scale of two bodies near 1, inside the search range of thesis 9.3).
4. **Extended Kalman filter** (appendix D) through every frame. State: the
   body's rotation ``R`` and centroid position ``c`` with their angular and linear
   velocities (``omega``, ``v``), a constant-velocity model with white
   acceleration noise; rotation errors are rotation vectors multiplied on the
   left. The structure is held fixed at the bundle-adjustment estimate: it is the
   maximum-likelihood structure over all key frames already, the thesis notes the
   filter changes the shape only slightly, and keeping it out of the state makes
   each update O(M) (a 12-dim state) instead of O(M^3) for a 3M+12 state. Each
   update is an iterated EKF (two Gauss-Newton steps) with Huber weights on the
   pixel residuals, so tracking outliers are down-weighted.

Two additions beyond the thesis, for a static camera:

* a **static body** (median image motion below ``static_motion_px``) is ok with the
  identity motion; its depth is not observable (one viewpoint), so its points are put on
  their viewing rays at depth 1 (the gauge), which is all a joint to it needs;
* **one-dof refinement** (:func:`refine_one_dof`, called by
  :func:`perception.shape_motion.estimate_shape_and_motion` when a static body exists): a
  body jointed to the static background turns about a fixed line or slides along a fixed
  direction in the camera frame. Bodies that move only a few pixels, seen nearly
  affinely, leave the free 6-DOF reconstruction in the depth-relief / rotation-angle
  valley (the axis drifts from frame to frame and no joint model fits), or are refused
  for too little parallax. :func:`fit_one_dof_motion` fits each one-dof model directly
  to the image tracks (depth per feature on its first-frame ray, the axis, one
  coordinate per frame); the model that explains the tracks (median per-feature
  reprojection RMS) replaces the free motion, a body that neither explains keeps it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.spatial.transform import Rotation

from perception.evidence import BodyMotion

__all__ = [
    "BundleAdjustmentResult",
    "MonocularConfig",
    "OneDofFit",
    "fit_one_dof_motion",
    "refine_one_dof",
    "rotation_only_residual",
    "bundle_adjust",
    "estimate_monocular_motion",
    "run_ekf",
    "select_keyframes",
    "triangulate",
]


@dataclass(frozen=True, kw_only=True)
class MonocularConfig:
    """Parameters of monocular shape and motion.

    Fields:
        min_features: fewest features a body needs (thesis ch. 8: 25).
        keyframe_motion_px: mean feature motion since the last key frame that
            makes a new key frame, pixels (thesis: "some threshold"; see module doc).
        max_keyframes: key frames kept for bundle adjustment (evenly subsampled
            beyond this, first and last kept).
        min_keyframes: when the body's largest mean motion from the first frame
            is too small for this many key frames at ``keyframe_motion_px``, the
            threshold is lowered to that motion divided by ``min_keyframes - 1``
            (not below ``min_keyframe_motion_px``): a door seen edge-on or a
            laptop screen turned 20 degrees moves only 5-10 px in the image.
        min_keyframe_motion_px: the lowest key-frame threshold, pixels (about ten
            times the tracking noise of rendered images).
        static_motion_px: a body whose features' median motion from the first
            frame never exceeds this is static: its motion is the identity and
            its structure is not observable from a static camera, pixels (the
            median of pure noise is ~1.7 px for 1 px tracking noise).
        min_parallax_px: the body is not reconstructed unless a pure rotation
            about the camera centre leaves at least this (root-median-square)
            reprojection error in
            some key frame (:func:`rotation_only_residual`), pixels; 3 px is about
            three times the two-frame noise for 0.5 px tracking noise.
        essential_threshold_px: RANSAC inlier threshold of the essential matrix
            and of PnP, pixels.
        ba_loss: robust loss of ``scipy.optimize.least_squares``.
        ba_f_scale_px: scale of the robust loss, pixels.
        ba_max_nfev: evaluation budget per bundle adjustment.
        ba_candidate_nfev: evaluation budget of the short adjustment that
            ranks the initialisations (only the best is adjusted fully).
        outlier_px: observations with a bundle-adjustment residual above this are
            removed and the adjustment rerun, pixels; a feature left with fewer
            than two observations is dropped.
        pixel_sigma: standard deviation of the image noise in the EKF, pixels.
        accel_sigma_rot: white angular-acceleration noise of the EKF, rad/s^2.
        accel_sigma_lin: white linear-acceleration noise of the EKF, (gauge
            units)/s^2 (the gauge is a mean depth of 1, ~1 m for table scenes).
        ekf_iterations: Gauss-Newton iterations per EKF update (1 = plain EKF).
        huber_px: Huber threshold of the EKF's pixel residuals, pixels.
        gate_px: residuals above this get zero weight in the EKF, pixels.
        min_points_per_frame: fewest observed features for an EKF update; frames
            with fewer get a NaN pose.
        min_depth: a point closer than this to a camera that sees it (gauge
            units: the mean depth is 1) counts as behind the camera.
        max_behind_share: a reconstruction with more points behind a camera than
            this share is rejected as degenerate; otherwise those points are dropped.
        max_depth_spread: a reconstruction whose depth standard deviation exceeds
            this share of its mean depth is rejected as degenerate (one rigid
            part of a table-top object spans well under half its distance).
        one_dof: when the scene has a static body, refit every moving body's motion
            relative to the (static) camera with one degree of freedom
            (:func:`refine_one_dof`; not in the thesis, see there).
        one_dof_nfev: evaluation budget of each one-dof fit.
        one_dof_starts: the initial joint coordinates are the 6-DOF estimate's times
            each of these factors (the depth-relief / angle valley is flat; the
            lowest cost wins).
        one_dof_revolute_margin: the revolute model is chosen over the prismatic one
            if its median per-feature RMS is below this share of the prismatic one's
            (a revolute joint with a far axis mimics a prismatic one: the simpler
            wins), or if it is merely lower while it turns at least
            ``one_dof_min_angle`` about an axis no farther from the body's median
            point than the body's extent.
        one_dof_min_angle: see above, radians (as ``min_revolute_angle`` of the joint
            fit).
        one_dof_max_rms_ratio: the one-dof motion is kept if its robust RMS is at
            most this times the free 6-DOF motion's ...
        one_dof_max_rms_px: ... or at most this, pixels (about 5 times the tracking
            noise of rendered images, 0.2-0.3 px); else the free motion stays.
        one_dof_init_parallax_px: ``min_parallax_px`` of the 6-DOF estimate used only
            to initialise a one-dof fit when the normal estimate refused the body.
    """

    min_features: int = 25
    keyframe_motion_px: float = 5.0
    max_keyframes: int = 20
    min_keyframes: int = 3
    min_keyframe_motion_px: float = 1.0
    static_motion_px: float = 2.0
    min_parallax_px: float = 3.0
    essential_threshold_px: float = 1.5
    ba_loss: str = "huber"
    ba_f_scale_px: float = 2.0
    ba_max_nfev: int = 100
    ba_candidate_nfev: int = 30
    outlier_px: float = 4.0
    pixel_sigma: float = 1.0
    accel_sigma_rot: float = 3.0
    accel_sigma_lin: float = 1.0
    ekf_iterations: int = 2
    huber_px: float = 2.0
    gate_px: float = 15.0
    min_points_per_frame: int = 6
    min_depth: float = 0.05
    max_behind_share: float = 0.1
    max_depth_spread: float = 0.5
    one_dof: bool = True
    one_dof_nfev: int = 150
    one_dof_starts: tuple = (0.7, 1.0)
    one_dof_revolute_margin: float = 0.8
    one_dof_min_angle: float = float(np.deg2rad(5.0))
    one_dof_max_rms_ratio: float = 1.5
    one_dof_max_rms_px: float = 1.5
    one_dof_init_parallax_px: float = 0.3

    def __post_init__(self):
        for name in (
            "min_features",
            "max_keyframes",
            "ba_max_nfev",
            "ba_candidate_nfev",
            "ekf_iterations",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if int(self.max_keyframes) < 2:
            raise ValueError(f"max_keyframes: expected >= 2, got {self.max_keyframes}")
        if int(self.min_keyframes) < 2:
            raise ValueError(f"min_keyframes: expected >= 2, got {self.min_keyframes}")
        if int(self.min_points_per_frame) < 3:
            raise ValueError(
                f"min_points_per_frame: expected >= 3, got {self.min_points_per_frame}"
            )
        for name in (
            "keyframe_motion_px",
            "min_keyframe_motion_px",
            "static_motion_px",
            "essential_threshold_px",
            "min_parallax_px",
            "ba_f_scale_px",
            "outlier_px",
            "pixel_sigma",
            "accel_sigma_rot",
            "accel_sigma_lin",
            "huber_px",
            "gate_px",
            "min_depth",
            "max_depth_spread",
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a positive value, got {value}")
        if not 0.0 <= self.max_behind_share <= 1.0:
            raise ValueError(
                f"max_behind_share: expected a share in [0, 1], got {self.max_behind_share}"
            )
        if self.ba_loss not in ("linear", "huber", "soft_l1", "cauchy", "arctan"):
            raise ValueError(f"ba_loss: expected a least_squares loss name, got {self.ba_loss!r}")


# --------------------------------------------------------------------------- key frames


def select_keyframes(
    uv, valid, *, motion_px: float = 10.0, min_common: int = 8, max_keyframes: int = 20
) -> np.ndarray:
    """Chooses key frames by the mean feature motion since the last key frame.

    Frame 0 is a key frame. Frame ``k`` becomes one when the mean image distance
    of the features valid in both the last key frame and ``k`` reaches
    ``motion_px``; frame ``k-1`` becomes one if fewer than ``min_common`` features
    are shared with the last key frame at ``k``; the last frame is added when it
    moved at least ``motion_px / 2`` since the last key frame. Beyond
    ``max_keyframes`` the list is subsampled evenly (first and last kept).

    Args:
        uv: (M, T, 2) pixel positions (NaN where invalid).
        valid: (M, T) bool.
        motion_px: the motion threshold, pixels (> 0).
        min_common: fewest shared features between consecutive key frames.
        max_keyframes: the most key frames returned (>= 2).

    Returns:
        (K,) int64 increasing frame indices, starting with 0.

    Raises:
        ValueError: on malformed input.
    """
    uv = np.asarray(uv, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if uv.ndim != 3 or uv.shape[2] != 2:
        raise ValueError(f"uv: expected shape (M, T, 2), got {uv.shape}")
    if valid.shape != uv.shape[:2]:
        raise ValueError(f"valid: expected shape {uv.shape[:2]}, got {valid.shape}")
    if not np.isfinite(motion_px) or motion_px <= 0:
        raise ValueError(f"motion_px: expected a positive distance in px, got {motion_px}")
    if int(max_keyframes) < 2:
        raise ValueError(f"max_keyframes: expected >= 2, got {max_keyframes}")
    num_t = uv.shape[1]
    keys = [0]

    def motion(a: int, b: int) -> tuple[float, int]:
        common = valid[:, a] & valid[:, b]
        n = int(common.sum())
        if n == 0:
            return 0.0, 0
        return float(np.mean(np.linalg.norm(uv[common, b] - uv[common, a], axis=1))), n

    for k in range(1, num_t):
        d, n = motion(keys[-1], k)
        if n < min_common and k - 1 > keys[-1]:
            keys.append(k - 1)
            d, n = motion(keys[-1], k)
        if n >= min_common and d >= motion_px:
            keys.append(k)
    if keys[-1] != num_t - 1:
        d, n = motion(keys[-1], num_t - 1)
        if n >= min_common and d >= motion_px / 2:
            keys.append(num_t - 1)
    keys = np.array(keys, dtype=np.int64)
    if len(keys) > max_keyframes:
        pick = np.unique(np.round(np.linspace(0, len(keys) - 1, int(max_keyframes))).astype(int))
        keys = keys[pick]
    return keys


# --------------------------------------------------------------------------- geometry


def _normalize(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Pixel (..., 2) -> normalized image coordinates (..., 2)."""
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * (uv[..., 1] - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    return np.stack([x, y], axis=-1)


def _project(K: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) -> pixels (..., 2)."""
    z = p[..., 2]
    u = K[0, 0] * p[..., 0] / z + K[0, 1] * p[..., 1] / z + K[0, 2]
    v = K[1, 1] * p[..., 1] / z + K[1, 2]
    return np.stack([u, v], axis=-1)


def triangulate(K, poses, uv) -> np.ndarray:
    """Linear (DLT) triangulation of one point seen in several views.

    Args:
        K: (3, 3) intrinsics.
        poses: (V, 4, 4) body motions ``X_v`` (``p_v = X_v p_0``), V >= 2.
        uv: (V, 2) the point's pixels in the V views.

    Returns:
        (3,) the point in the frame-0 camera frame (NaN when the views are degenerate).

    Raises:
        ValueError: on malformed input.
    """
    K = np.asarray(K, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or poses.shape[0] < 2:
        raise ValueError(f"poses: expected shape (V >= 2, 4, 4), got {poses.shape}")
    if uv.shape != (poses.shape[0], 2):
        raise ValueError(f"uv: expected shape ({poses.shape[0]}, 2), got {uv.shape}")
    x = _normalize(K, uv)
    P = poses[:, :3, :]
    A = np.concatenate(
        [x[:, :1] * P[:, 2] - P[:, 0], x[:, 1:2] * P[:, 2] - P[:, 1]],
        axis=0,
    )
    A /= np.linalg.norm(A, axis=1, keepdims=True) + 1e-300
    _, s, Vt = np.linalg.svd(A)
    Xh = Vt[-1]
    if abs(Xh[3]) < 1e-12:
        return np.full(3, np.nan)
    return Xh[:3] / Xh[3]


def _triangulate_many(K, key_poses, uv_k, valid_k, rows) -> np.ndarray:
    """Triangulates features ``rows`` from every key frame with a known pose."""
    out = np.full((len(rows), 3), np.nan)
    good_pose = np.all(np.isfinite(key_poses), axis=(1, 2))
    for n, j in enumerate(rows):
        views = valid_k[j] & good_pose
        if views.sum() < 2:
            continue
        X = triangulate(K, key_poses[views], uv_k[j, views])
        if not np.all(np.isfinite(X)):
            continue
        depth = np.einsum("vij,j->vi", key_poses[views, :3, :3], X)[:, 2] + key_poses[views, 2, 3]
        if np.any(depth <= 1e-6):
            continue
        proj = _project(
            K, np.einsum("vij,j->vi", key_poses[views, :3, :3], X) + key_poses[views, :3, 3]
        )
        if np.max(np.linalg.norm(proj - uv_k[j, views], axis=1)) > 10.0:
            continue
        out[n] = X
    return out


# --------------------------------------------------------------------------- bundle adjustment


@dataclass(frozen=True, kw_only=True)
class BundleAdjustmentResult:
    """The result of :func:`bundle_adjust`.

    Fields:
        poses: (V, 4, 4) refined body motions of the views (view 0 unchanged).
        points: (M, 3) refined structure in the frame-0 camera frame.
        residuals: (n_obs,) reprojection error of each observation, pixels.
        initial_rms: RMS reprojection error before, pixels.
        final_rms: RMS reprojection error after, pixels.
        success: the optimizer's flag.
        cost: the final robust cost (half the sum of the robust squared residuals).
    """

    poses: np.ndarray
    points: np.ndarray
    residuals: np.ndarray
    initial_rms: float
    final_rms: float
    success: bool
    cost: float


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
            np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
            np.stack([-v[..., 1], v[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors -> (N, 3, 3) left Jacobians of SO(3)."""
    theta = np.linalg.norm(phi, axis=1)
    S = _skew(phi)
    S2 = S @ S
    small = theta < 1e-6
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0, (th - np.sin(th)) / th**3)
    return np.eye(3)[None] + a[:, None, None] * S + b[:, None, None] * S2


def _projection_jacobian(K: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2, 3) d pixel / d point."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    J = np.zeros((p.shape[0], 2, 3))
    J[:, 0, 0] = K[0, 0] / z
    J[:, 0, 1] = K[0, 1] / z
    J[:, 0, 2] = -(K[0, 0] * x + K[0, 1] * y) / z**2
    J[:, 1, 1] = K[1, 1] / z
    J[:, 1, 2] = -K[1, 1] * y / z**2
    return J


def bundle_adjust(
    K,
    poses,
    points,
    view_index,
    point_index,
    uv,
    *,
    loss: str = "huber",
    f_scale_px: float = 2.0,
    max_nfev: int = 100,
    gauge_mean_depth: float | None = 1.0,
    gauge_weight: float = 100.0,
) -> BundleAdjustmentResult:
    """Minimizes the reprojection error over view poses and points (appendix C).

    ``sum_obs rho(|pi(K (R_v X_j + t_v)) - uv|^2)`` with a robust loss ``rho``,
    solved by scipy's trust-region reflective method with an analytic sparse
    Jacobian (each observation depends on 6 pose and 3 point parameters) and the
    LSMR sub-problem solver. View 0 is held fixed (the rotation and translation
    gauge); the scale gauge is fixed by a soft residual ``gauge_weight * (mean
    point depth - gauge_mean_depth)`` (off when ``gauge_mean_depth`` is None).

    Args:
        K: (3, 3) intrinsics.
        poses: (V, 4, 4) initial body motions ``X_v`` of the views.
        points: (M, 3) initial points, frame-0 camera frame.
        view_index: (n_obs,) int, the view of each observation.
        point_index: (n_obs,) int, the point of each observation.
        uv: (n_obs, 2) observed pixels.
        loss: robust loss name for ``scipy.optimize.least_squares``.
        f_scale_px: the loss scale, pixels.
        max_nfev: evaluation budget.
        gauge_mean_depth: the mean depth the points are held to, or None.
        gauge_weight: weight of the gauge residual (pixels per unit of depth).

    Returns:
        A :class:`BundleAdjustmentResult`.

    Raises:
        ValueError: on malformed input (shapes, indices out of range, non-finite values).
    """
    K = np.asarray(K, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    vi = np.asarray(view_index, dtype=np.int64)
    pi = np.asarray(point_index, dtype=np.int64)
    uv = np.asarray(uv, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses: expected shape (V, 4, 4), got {poses.shape}")
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected shape (M, 3), got {points.shape}")
    n_obs = vi.shape[0]
    if pi.shape != (n_obs,) or uv.shape != (n_obs, 2):
        raise ValueError(
            f"point_index, uv: expected shapes ({n_obs},) and ({n_obs}, 2), "
            f"got {pi.shape} and {uv.shape}"
        )
    if n_obs == 0:
        raise ValueError("view_index: expected at least one observation, got 0")
    if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(points)) and np.all(np.isfinite(uv))):
        raise ValueError("poses, points, uv: expected finite values")
    num_v, num_m = poses.shape[0], points.shape[0]
    if vi.min() < 0 or vi.max() >= num_v or pi.min() < 0 or pi.max() >= num_m:
        raise ValueError("view_index, point_index: indices out of range")
    rv0 = Rotation.from_matrix(poses[1:, :3, :3]).as_rotvec() if num_v > 1 else np.zeros((0, 3))
    x0 = np.concatenate([np.c_[rv0, poses[1:, :3, 3]].ravel(), points.ravel()])
    n_pose = 6 * (num_v - 1)
    gauge = gauge_mean_depth is not None

    def unpack(x):
        phi = np.zeros((num_v, 3))
        ts = np.empty((num_v, 3))
        Rs = np.empty((num_v, 3, 3))
        Rs[0] = poses[0, :3, :3]
        ts[0] = poses[0, :3, 3]
        if num_v > 1:
            pp = x[:n_pose].reshape(-1, 6)
            phi[1:] = pp[:, :3]
            Rs[1:] = Rotation.from_rotvec(pp[:, :3]).as_matrix()
            ts[1:] = pp[:, 3:]
        return phi, Rs, ts, x[n_pose:].reshape(-1, 3)

    def camera_points(x):
        phi, Rs, ts, X = unpack(x)
        q = np.einsum("nij,nj->ni", Rs[vi], X[pi])
        p = q + ts[vi]
        p[:, 2] = np.where(np.abs(p[:, 2]) < 1e-9, 1e-9, p[:, 2])
        return phi, Rs, X, q, p

    def fun(x):
        _, _, X, _, p = camera_points(x)
        r = (_project(K, p) - uv).ravel()
        if gauge:
            r = np.append(r, gauge_weight * (X[:, 2].mean() - gauge_mean_depth))
        return r

    obs = np.arange(n_obs)
    moving = vi > 0
    # Sparsity: each observation row has 6 pose columns (moving views) and 3 point columns.
    r_idx = np.repeat(2 * obs[:, None] + np.arange(2)[None, :], 3, axis=1)  # (n, 6)
    pt_cols = n_pose + 3 * pi[:, None] + np.tile(np.arange(3), 2)[None, :]
    pose_rows = np.repeat(2 * obs[moving][:, None] + np.arange(2)[None, :], 6, axis=1)
    pose_cols = 6 * (vi[moving] - 1)[:, None] + np.tile(np.arange(6), 2)[None, :]

    def jac(x):
        phi, Rs, X, q, p = camera_points(x)
        Jp = _projection_jacobian(K, p)  # (n, 2, 3)
        J_pt = Jp @ Rs[vi]  # d r / d X_j
        rows = [r_idx.ravel()]
        cols = [pt_cols.ravel()]
        vals = [J_pt.reshape(n_obs, 6)]
        if np.any(moving):
            Jl = _left_jacobian(phi)[vi[moving]]
            J_rot = -Jp[moving] @ _skew(q[moving]) @ Jl
            J_pose = np.concatenate([J_rot, Jp[moving]], axis=2)  # (n', 2, 6)
            rows.append(pose_rows.ravel())
            cols.append(pose_cols.ravel())
            vals.append(J_pose.reshape(-1, 12))
        rows = np.concatenate(rows)
        cols = np.concatenate(cols)
        vals = np.concatenate([v.ravel() for v in vals])
        n_rows = 2 * n_obs
        if gauge:
            rows = np.append(rows, np.full(num_m, n_rows))
            cols = np.append(cols, n_pose + 3 * np.arange(num_m) + 2)
            vals = np.append(vals, np.full(num_m, gauge_weight / num_m))
            n_rows += 1
        J = coo_matrix((vals, (rows, cols)), shape=(n_rows, x0.size)).tocsr()
        return J

    r0 = fun(x0)[: 2 * n_obs]
    initial_rms = float(np.sqrt(np.mean(np.sum(r0.reshape(-1, 2) ** 2, axis=1))))
    # Two stages: the robust loss with a wide scale first (a robust loss whose
    # scale is far below the initial residuals stalls the trust region), then
    # with the requested scale from there.
    x = x0
    med = float(np.median(np.abs(r0))) if r0.size else 0.0
    scales = [max(f_scale_px, 3.0 * med), f_scale_px] if loss != "linear" else [f_scale_px]
    for scale in scales:
        res = least_squares(
            fun,
            x,
            jac=jac,
            method="trf",
            x_scale=1.0,
            loss=loss,
            f_scale=scale,
            max_nfev=max_nfev,
            xtol=1e-10,
            tr_solver="lsmr",
        )
        x = res.x
    _, Rs, ts, X = unpack(res.x)
    out = np.tile(np.eye(4), (num_v, 1, 1))
    out[:, :3, :3] = Rs
    out[:, :3, 3] = ts
    err = np.linalg.norm(res.fun[: 2 * n_obs].reshape(-1, 2), axis=1)
    return BundleAdjustmentResult(
        poses=out,
        points=X,
        residuals=err,
        initial_rms=initial_rms,
        final_rms=float(np.sqrt(np.mean(err**2))),
        success=bool(res.success),
        cost=float(res.cost),
    )


# --------------------------------------------------------------------------- EKF


def run_ekf(
    K,
    points,
    uv,
    valid,
    t,
    *,
    config: MonocularConfig = MonocularConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """Tracks a rigid body's pose through every frame with an extended Kalman filter.

    The structure is fixed. See the module docstring for the state and models.

    Args:
        K: (3, 3) intrinsics.
        points: (M, 3) the structure in the frame-0 camera frame (finite).
        uv: (M, T, 2) observed pixels (NaN where invalid).
        valid: (M, T) bool.
        t: (T,) timestamps, seconds.
        config: the parameters (``pixel_sigma``, ``accel_sigma_*``,
            ``ekf_iterations``, ``huber_px``, ``gate_px``, ``min_points_per_frame``).

    Returns:
        ``(poses, inlier_share)``: (T, 4, 4) the filtered motions (identity at frame
        0, NaN where a frame had too few usable observations) and (M,) the share
        of each feature's observations that passed the gate.

    Raises:
        ValueError: on malformed input.
    """
    K = np.asarray(K, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    t = np.asarray(t, dtype=np.float64)
    m = points.shape[0]
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise ValueError(f"points: expected finite (M, 3), got shape {points.shape}")
    if uv.shape[:1] != (m,) or uv.ndim != 3 or uv.shape[2] != 2:
        raise ValueError(f"uv: expected shape ({m}, T, 2), got {uv.shape}")
    num_t = uv.shape[1]
    if valid.shape != (m, num_t):
        raise ValueError(f"valid: expected shape {(m, num_t)}, got {valid.shape}")
    if t.shape != (num_t,):
        raise ValueError(f"t: expected shape ({num_t},), got {t.shape}")
    c0 = points.mean(axis=0)
    Pc = points - c0
    R = np.eye(3)
    c = c0.copy()
    w = np.zeros(3)
    v = np.zeros(3)
    cov = np.diag([1e-12] * 6 + [1.0] * 6)
    poses = np.full((num_t, 4, 4), np.nan)
    poses[0] = np.eye(4)
    passed = np.zeros(m)
    seen = np.zeros(m)
    inv_var = 1.0 / config.pixel_sigma**2
    qr, ql = config.accel_sigma_rot**2, config.accel_sigma_lin**2
    for k in range(num_t):
        if k > 0:
            dt = float(t[k] - t[k - 1])
            R = Rotation.from_rotvec(w * dt).as_matrix() @ R
            c = c + v * dt
            F = np.eye(12)
            F[0:3, 0:3] = Rotation.from_rotvec(w * dt).as_matrix()
            F[0:3, 6:9] = dt * np.eye(3)
            F[3:6, 9:12] = dt * np.eye(3)
            Q = np.zeros((12, 12))
            for a, b, q in ((0, 6, qr), (3, 9, ql)):
                Q[a : a + 3, a : a + 3] = q * dt**3 / 3 * np.eye(3)
                Q[a : a + 3, b : b + 3] = q * dt**2 / 2 * np.eye(3)
                Q[b : b + 3, a : a + 3] = q * dt**2 / 2 * np.eye(3)
                Q[b : b + 3, b : b + 3] = q * dt * np.eye(3)
            cov = F @ cov @ F.T + Q
        obs = valid[:, k] & np.all(np.isfinite(uv[:, k]), axis=1)
        if obs.sum() < config.min_points_per_frame:
            continue
        z = uv[obs, k]
        Pj = Pc[obs]
        prior = (R, c, w, v)
        cov_inv = np.linalg.inv(cov)
        delta = np.zeros(12)
        weights = np.ones(obs.sum())
        ok = True
        for _ in range(int(config.ekf_iterations)):
            Ri = Rotation.from_rotvec(delta[0:3]).as_matrix() @ prior[0]
            ci = prior[1] + delta[3:6]
            q = Pj @ Ri.T
            p = q + ci
            if np.any(p[:, 2] <= 1e-6):
                ok = False
                break
            r = z - _project(K, p)
            e = np.linalg.norm(r, axis=1)
            weights = np.where(e <= config.huber_px, 1.0, config.huber_px / np.maximum(e, 1e-12))
            weights[e > config.gate_px] = 0.0
            if np.count_nonzero(weights) < config.min_points_per_frame:
                ok = False
                break
            x_, y_, z_ = p[:, 0], p[:, 1], p[:, 2]
            Jp = np.zeros((p.shape[0], 2, 3))
            Jp[:, 0, 0] = K[0, 0] / z_
            Jp[:, 0, 1] = K[0, 1] / z_
            Jp[:, 0, 2] = -(K[0, 0] * x_ + K[0, 1] * y_) / z_**2
            Jp[:, 1, 1] = K[1, 1] / z_
            Jp[:, 1, 2] = -K[1, 1] * y_ / z_**2
            H = np.zeros((p.shape[0], 2, 12))
            H[:, :, 0:3] = -Jp @ _skew(q)
            H[:, :, 3:6] = Jp
            H = H.reshape(-1, 12)
            Wd = np.repeat(weights, 2) * inv_var
            info = cov_inv + H.T @ (H * Wd[:, None])
            rhs = H.T @ (Wd * (r.ravel() + H @ delta))
            delta = np.linalg.solve(info, rhs)
        if not ok:
            continue
        R = Rotation.from_rotvec(delta[0:3]).as_matrix() @ prior[0]
        c = prior[1] + delta[3:6]
        w = prior[2] + delta[6:9]
        v = prior[3] + delta[9:12]
        cov = np.linalg.inv(info)
        cov = 0.5 * (cov + cov.T)
        if k == 0:
            R, c = np.eye(3), c0.copy()
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = c - R @ c0
        poses[k] = X
        idx = np.flatnonzero(obs)
        seen[idx] += 1
        passed[idx] += weights > 0
    share = np.where(seen > 0, passed / np.maximum(seen, 1), 0.0)
    return poses, share


# --------------------------------------------------------------------------- one-dof motion


@dataclass(frozen=True, kw_only=True)
class OneDofFit:
    """A body's motion relative to the static camera fitted with one degree of freedom.

    Fields:
        kind: ``"revolute"`` (rotation about a fixed line) or ``"prismatic"``
            (translation along a fixed direction).
        points: (M, 3) first-frame points on their viewing rays, gauge mean depth 1.
        axis: (3,) unit direction of the rotation axis or of the translation.
        point: (3,) a point on the rotation axis (NaN for prismatic).
        q: (T,) joint coordinate per frame (radians, or gauge units), ``q[0] = 0``; NaN
            in frames with fewer than ``min_points_per_frame`` observations.
        rms_px: root-mean-square reprojection error over the observations, pixels.
        robust_rms_px: the same from the robust (Huber) cost, pixels.
        median_feature_rms_px: the median over the features of each feature's RMS
            error, pixels (insensitive to a minority of bad tracks, e.g. features on
            an occlusion boundary that follow neither body).
        num_observations: observations used.
    """

    kind: str
    points: np.ndarray
    axis: np.ndarray
    point: np.ndarray
    q: np.ndarray
    rms_px: float
    robust_rms_px: float
    median_feature_rms_px: float
    num_observations: int

    def poses(self) -> np.ndarray:
        """(T, 4, 4) motions ``p_t = X_t p_0`` (NaN where ``q`` is NaN)."""
        num_t = len(self.q)
        X = np.tile(np.eye(4), (num_t, 1, 1))
        q = np.nan_to_num(self.q)
        if self.kind == "revolute":
            R = Rotation.from_rotvec(q[:, None] * self.axis[None]).as_matrix()
            X[:, :3, :3] = R
            X[:, :3, 3] = self.point[None] - R @ self.point
        else:
            X[:, :3, 3] = q[:, None] * self.axis[None]
        X[~np.isfinite(self.q)] = np.nan
        return X


def _orthonormal_pair(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def fit_one_dof_motion(
    K,
    uv,
    valid,
    *,
    kind: str,
    depths,
    axis,
    point=None,
    q=None,
    f_scale_px: float = 1.0,
    max_nfev: int = 100,
    max_frames: int = 30,
    max_features: int = 60,
    gauss_newton_iterations: int = 5,
    min_points_per_frame: int = 6,
) -> OneDofFit:
    """Fits a one-degree-of-freedom motion of a body directly to its image tracks.

    The camera is static; the body either turns about a fixed line (``revolute``) or
    slides along a fixed direction (``prismatic``). Unknowns: the depth of every
    feature along its first-frame viewing ray (so the first frame is reproduced
    exactly), the axis (two angles; for a revolute joint also the line's position,
    two coordinates across it) and one joint coordinate per frame. Robust (Huber)
    least squares (scipy ``least_squares``, sparse finite-difference Jacobian). The
    scale gauge is fixed by holding the depth of the most observed feature; the result
    is scaled to a mean depth of 1 like :func:`estimate_monocular_motion`.

    Compared with six free pose parameters per frame, one parameter per frame and a
    fixed axis remove the depth-relief / rotation-angle ambiguity of a nearly affine
    view, which makes a free 6-DOF fit drift when a body moves only a few pixels.

    Args:
        K: (3, 3) intrinsics.
        uv: (M, T, 2) pixels (NaN where invalid); ``uv[:, 0]`` must be valid.
        valid: (M, T) bool.
        kind: ``"revolute"`` or ``"prismatic"``.
        depths: (M,) initial positive depths (any common scale).
        axis: (3,) initial axis direction.
        point: (3,) initial point on the revolute axis (same scale as ``depths``).
        q: (T,) initial joint coordinates (default zeros).
        f_scale_px: Huber scale, pixels.
        max_nfev: evaluation budget.
        max_frames: frames (evenly spread) in the joint fit of structure and axis.
        max_features: features (evenly spread) in that fit; the others' depths are
            then fitted one by one with the motion held.
        gauss_newton_iterations: iterations of the per-frame coordinate refinement
            that then covers every frame.
        min_points_per_frame: fewer observations in a frame give a NaN coordinate.

    Returns:
        A :class:`OneDofFit`.

    Raises:
        ValueError: on malformed input.
    """
    K = np.asarray(K, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if kind not in ("revolute", "prismatic"):
        raise ValueError(f"kind: expected 'revolute' or 'prismatic', got {kind!r}")
    if uv.ndim != 3 or uv.shape[2] != 2 or valid.shape != uv.shape[:2]:
        raise ValueError(f"uv, valid: expected (M, T, 2) and (M, T), got {uv.shape}, {valid.shape}")
    m, num_t, _ = uv.shape
    valid = valid & np.all(np.isfinite(uv), axis=2)
    if not np.all(valid[:, 0]):
        raise ValueError("valid: every feature must be observed in frame 0")
    depths = np.asarray(depths, dtype=np.float64)
    if depths.shape != (m,) or not np.all(np.isfinite(depths)) or np.any(depths <= 0):
        raise ValueError(f"depths: expected ({m},) positive values, got shape {depths.shape}")
    a0 = np.asarray(axis, dtype=np.float64)
    if a0.shape != (3,) or not np.all(np.isfinite(a0)) or np.linalg.norm(a0) == 0:
        raise ValueError(f"axis: expected a finite non-zero (3,) vector, got {a0}")
    a0 = a0 / np.linalg.norm(a0)
    c0 = np.zeros(3) if point is None else np.asarray(point, dtype=np.float64)
    if kind == "revolute" and (c0.shape != (3,) or not np.all(np.isfinite(c0))):
        raise ValueError(f"point: expected a finite (3,) point for a revolute fit, got {point}")
    q0 = np.zeros(num_t) if q is None else np.nan_to_num(np.asarray(q, dtype=np.float64))
    if q0.shape != (num_t,):
        raise ValueError(f"q: expected shape ({num_t},), got {q0.shape}")
    x0 = _normalize(K, uv[:, 0])
    rays = np.c_[x0, np.ones(m)]
    e1, e2 = _orthonormal_pair(a0)
    fixed = int(np.argmax(valid.sum(axis=1)))
    # At most ``max_features`` evenly spread features (and the gauge feature) in the
    # joint fit; the others' depths follow with the motion held (one scalar each).
    sub = np.unique(np.r_[np.round(np.linspace(0, m - 1, max_features)).astype(int), fixed])
    free = np.setdiff1d(sub, [fixed])
    rest = np.setdiff1d(np.arange(m), sub)
    counts = valid.sum(axis=0)
    observed = np.flatnonzero(counts >= min_points_per_frame)
    observed = observed[observed > 0]
    if len(observed) == 0:
        raise ValueError("valid: no frame after frame 0 has enough observations")
    # The fit uses at most ``max_frames`` evenly spread frames; the others get their
    # coordinate afterwards with the structure and axis held (one scalar per frame).
    pick = np.unique(np.round(np.linspace(0, len(observed) - 1, max_frames)).astype(int))
    frames = observed[pick]
    fi = np.full(num_t, -1, dtype=np.int64)
    fi[frames] = np.arange(len(frames))
    obs = np.zeros_like(valid)
    obs[np.ix_(sub, frames)] = valid[np.ix_(sub, frames)]
    oi, ot = np.nonzero(obs)
    ok_ = fi[ot]
    target = uv[oi, ot]
    n_axis = 4 if kind == "revolute" else 2
    n_free = len(free)

    def unpack(x):
        d = depths.copy()
        d[free] = depths[free] * np.exp(x[:n_free])
        v = x[n_free : n_free + n_axis]
        a = a0 + v[0] * e1 + v[1] * e2
        a = a / np.linalg.norm(a)
        c = c0 + v[2] * e1 + v[3] * e2 if kind == "revolute" else c0
        return d, a, c, x[n_free + n_axis :]

    def residuals(d, a, c, idx, th, tgt):
        p = d[idx, None] * rays[idx]
        if kind == "prismatic":
            p = p + th[:, None] * a[None]
        else:
            r = p - c
            cos, sin = np.cos(th)[:, None], np.sin(th)[:, None]
            p = r * cos + np.cross(a[None], r) * sin + a[None] * (r @ a)[:, None] * (1 - cos) + c
        z = np.maximum(p[:, 2], 1e-6)
        u = K[0, 0] * p[:, 0] / z + K[0, 1] * p[:, 1] / z + K[0, 2]
        w = K[1, 1] * p[:, 1] / z + K[1, 2]
        return np.stack([u - tgt[:, 0], w - tgt[:, 1]], axis=1)

    def fun(x):
        d, a, c, qq = unpack(x)
        return residuals(d, a, c, oi, qq[ok_], target).T.ravel()

    n_obs = len(oi)
    rows = np.arange(2 * n_obs)
    col_d = np.full(m, -1, dtype=np.int64)
    col_d[free] = np.arange(n_free)
    dcol = col_d[oi]
    has_d = dcol >= 0
    r_list, c_list = [], []
    for half in (0, 1):
        rr = rows[half * n_obs : (half + 1) * n_obs]
        r_list += [rr[has_d], np.repeat(rr, n_axis), rr]
        c_list += [
            dcol[has_d],
            np.tile(np.arange(n_free, n_free + n_axis), n_obs),
            n_free + n_axis + ok_,
        ]
    rr = np.concatenate(r_list)
    cc = np.concatenate(c_list)
    n_x = n_free + n_axis + len(frames)
    sparsity = coo_matrix((np.ones(len(rr)), (rr, cc)), shape=(2 * n_obs, n_x)).tocsr()
    x_init = np.zeros(n_x)
    x_init[n_free + n_axis :] = q0[frames]
    res = least_squares(
        fun,
        x_init,
        jac_sparsity=sparsity,
        loss="huber",
        f_scale=f_scale_px,
        max_nfev=max_nfev,
        xtol=1e-10,
    )
    d, a, c, qq = unpack(res.x)
    q_all = np.full(num_t, np.nan)
    q_all[0] = 0.0
    q_all[observed] = np.interp(observed, frames, qq)
    step = 1e-6
    if len(rest):
        # The remaining features' depths: Gauss-Newton on log-depth, one per feature.
        mask = np.zeros_like(valid)
        mask[np.ix_(rest, frames)] = valid[np.ix_(rest, frames)]
        ri, rt = np.nonzero(mask)
        tgt_r = uv[ri, rt]
        med = float(np.median(d[sub]))
        d[rest] = np.where(np.isfinite(d[rest]) & (d[rest] > 0), d[rest], med)
        for _ in range(gauss_newton_iterations):
            r0 = residuals(d, a, c, ri, q_all[rt], tgt_r)
            d_step = d.copy()
            d_step[rest] *= np.exp(step)
            J = (residuals(d_step, a, c, ri, q_all[rt], tgt_r) - r0) / step
            norm = np.linalg.norm(r0, axis=1)
            w = np.where(norm <= f_scale_px, 1.0, f_scale_px / np.maximum(norm, 1e-12))
            num = np.bincount(ri, weights=w * np.sum(J * r0, axis=1), minlength=m)
            den = np.bincount(ri, weights=w * np.sum(J * J, axis=1), minlength=m)
            upd = np.where(den > 0, num / np.maximum(den, 1e-12), 0.0)
            d[rest] *= np.exp(-np.clip(upd[rest], -0.5, 0.5))
    # Every observed frame's coordinate: Gauss-Newton on one scalar per frame, with
    # Huber weights, vectorized over the frames.
    vi, vt = np.nonzero(valid[:, observed])
    vt_frame = observed[vt]
    tgt = uv[vi, vt_frame]
    for _ in range(gauss_newton_iterations):
        th = q_all[vt_frame]
        r0 = residuals(d, a, c, vi, th, tgt)
        J = (residuals(d, a, c, vi, th + step, tgt) - r0) / step
        norm = np.linalg.norm(r0, axis=1)
        w = np.where(norm <= f_scale_px, 1.0, f_scale_px / np.maximum(norm, 1e-12))
        num = np.bincount(vt, weights=w * np.sum(J * r0, axis=1), minlength=len(observed))
        den = np.bincount(vt, weights=w * np.sum(J * J, axis=1), minlength=len(observed))
        q_all[observed] -= np.where(den > 0, num / np.maximum(den, 1e-12), 0.0)
    r_fin = residuals(d, a, c, vi, q_all[vt_frame], tgt)
    sq = np.sum(r_fin**2, axis=1)
    n_all = len(vi)
    huber = np.where(np.sqrt(sq) <= f_scale_px, sq, 2 * f_scale_px * np.sqrt(sq) - f_scale_px**2)
    scale = 1.0 / float(np.mean(d))
    if kind == "prismatic":
        q_all = q_all * scale
        c = np.full(3, np.nan)
    else:
        c = c * scale
    return OneDofFit(
        kind=kind,
        points=(d * scale)[:, None] * rays,
        axis=a,
        point=c,
        q=q_all,
        rms_px=float(np.sqrt(np.mean(sq))),
        robust_rms_px=float(np.sqrt(np.mean(huber))),
        median_feature_rms_px=float(
            np.median(
                np.sqrt(
                    np.bincount(vi, weights=sq, minlength=m)
                    / np.maximum(np.bincount(vi, minlength=m), 1)
                )[np.bincount(vi, minlength=m) > 0]
            )
        ),
        num_observations=int(n_all),
    )


def _robust_rms(r: np.ndarray, f_scale: float) -> float:
    """Root of the mean Huber cost of (n, 2) residuals, pixels."""
    n = np.linalg.norm(r, axis=1)
    h = np.where(n <= f_scale, n**2, 2 * f_scale * n - f_scale**2)
    return float(np.sqrt(np.mean(h))) if len(h) else float("inf")


def _motion_reprojection(K, motion: BodyMotion, uv, valid, rows, f_scale) -> float:
    """Median per-feature RMS reprojection error of a ``BodyMotion`` on its tracks, px."""
    pos = {int(r): k for k, r in enumerate(rows)}
    idx = np.array([pos[int(r)] for r in motion.feature_rows], dtype=np.int64)
    traj = motion.trajectory()
    ok = valid[idx] & np.all(np.isfinite(traj), axis=2) & (traj[..., 2] > 1e-6)
    if not ok.any():
        return float("inf")
    fi, _ = np.nonzero(ok)
    sq = np.sum((_project(K, traj[ok]) - uv[idx][ok]) ** 2, axis=1)
    n = np.bincount(fi, minlength=len(idx))
    per = np.sqrt(np.bincount(fi, weights=sq, minlength=len(idx))[n > 0] / n[n > 0])
    return float(np.median(per))


def _slide_init(K, uv, valid):
    """A prismatic start from the image alone: the focus of expansion and depth 1.

    Under a pure translation every track lies on a line through the focus of
    expansion (the image of the direction); it is the least-squares intersection of
    the first-to-last track lines, weighted by their length. The per-frame
    coordinate follows from the first-order image motion of points at depth 1, and
    then each feature's relative depth from its own motion.
    """
    num_t = uv.shape[1]
    last = np.where(valid, np.arange(num_t)[None], -1).max(axis=1)
    ok = last > 0
    if ok.sum() < 2:
        return None
    p0 = np.c_[uv[ok, 0], np.ones(ok.sum())]
    p1 = np.c_[uv[ok, last[ok]], np.ones(ok.sum())]
    lines = np.cross(p0, p1)
    length = np.linalg.norm(p1[:, :2] - p0[:, :2], axis=1)
    if length.max() <= 0:
        return None
    n = np.linalg.norm(lines[:, :2], axis=1)
    use = n > 0
    lines = lines[use] / n[use, None] * length[use, None]
    e = np.linalg.svd(lines)[2][-1]
    a = np.linalg.solve(K, e)
    a = a / np.linalg.norm(a)
    x0 = _normalize(K, uv[:, 0])
    g = a[None, :2] - x0 * a[2]
    dx = _normalize(K, np.nan_to_num(uv)) - x0[:, None]
    gg = np.sum(g**2, axis=1)
    q = np.zeros(num_t)
    for t in range(1, num_t):
        v = valid[:, t] & (gg > 1e-12)
        if v.any():
            q[t] = float(np.median(np.sum(dx[v, t] * g[v], axis=1) / gg[v]))
    # Relative depths from the same first-order motion, d_i = q_t |g_i|^2 / (g_i . dx_i),
    # over the frames of largest motion; normalised to a mean of 1.
    proj = np.sum(dx * g[:, None], axis=2)
    big = valid & (np.abs(q)[None] >= 0.5 * np.abs(q).max()) & (np.abs(proj) > 1e-9)
    ratio = np.where(big, q[None] * gg[:, None] / np.where(big, proj, 1.0), np.nan)
    ratio = np.where(ratio > 0, ratio, np.nan)
    has = np.any(np.isfinite(ratio), axis=1)
    depths = np.ones(len(ratio))
    if has.any():
        depths[has] = np.nanmedian(ratio[has], axis=1)
        depths[~has] = np.median(depths[has])
    depths = np.clip(depths / np.mean(depths), 0.3, 3.0)
    return a, q, depths


def _one_dof_inits(motion: BodyMotion, depth_of: dict, rows0, K, uv0, valid0):
    """Starts ``(kind, axis, point, q, depths)`` from a 6-DOF estimate and from the image."""
    num_t = uv0.shape[1]
    depths = np.ones(len(rows0))
    inits = []
    slide = _slide_init(K, uv0, valid0)
    if slide is not None:
        inits.append(("prismatic", slide[0], None, slide[1], slide[2]))
    if not motion.ok:
        return inits
    med = float(np.median(motion.points[:, 2]))
    depths = np.array([depth_of.get(int(r), med) for r in rows0])
    depths = np.where(depths > 0, depths, med)
    X = motion.poses
    good = np.all(np.isfinite(X), axis=(1, 2))
    rv = np.zeros((num_t, 3))
    rv[good] = Rotation.from_matrix(X[good, :3, :3]).as_rotvec()
    ang = np.linalg.norm(rv, axis=1)
    if ang.max() > np.deg2rad(1.0):
        big = good & (ang > 0.3 * ang.max())
        a = np.linalg.svd(rv[big])[2][0]
        a = a if a @ rv[int(np.argmax(ang))] > 0 else -a
        A = np.concatenate([np.eye(3) - x[:3, :3] for x in X[big]])
        b = np.concatenate([x[:3, 3] for x in X[big]])
        c = np.linalg.lstsq(A, b, rcond=None)[0]
        inits.append(("revolute", a, c, rv @ a, depths))
    tr = np.where(good[:, None], X[:, :3, 3], 0.0)
    n = np.linalg.norm(tr, axis=1)
    if n.max() > 0:
        d = tr[int(np.argmax(n))] / n.max()
        inits.append(("prismatic", d, None, tr @ d, depths))
    return inits


def refine_one_dof(
    uv,
    valid,
    t,
    K,
    motion: BodyMotion,
    *,
    body: int,
    feature_rows,
    config: MonocularConfig = MonocularConfig(),
) -> tuple[BodyMotion, dict]:
    """A body's motion relative to a static camera refitted with one degree of freedom.

    Not in the thesis; used when the scene has a static body (identity motion), so the
    camera is fixed to it and a body jointed to it turns about a fixed line or slides
    along a fixed direction in the camera frame. A body that moves a few pixels only,
    seen nearly affinely, leaves the free 6-DOF reconstruction (bundle adjustment and
    EKF) in the depth-relief / rotation-angle valley: the motion drifts and no joint
    model fits its trajectories. Here both one-dof models are fitted to the image
    tracks (:func:`fit_one_dof_motion`, initialised from the 6-DOF estimate, which is
    recomputed with ``one_dof_init_parallax_px`` when the normal one was refused), the
    revolute one wins if clearly better (``one_dof_revolute_margin``), and it replaces
    the free motion only if it explains the tracks about as well
    (``one_dof_max_rms_ratio``) or within ``one_dof_max_rms_px``. A free body (a box
    tumbling on the table) is explained by neither and keeps its 6-DOF motion.

    Args:
        uv: (M, T, 2) the body's feature pixels (NaN where invalid).
        valid: (M, T) bool.
        t: (T,) timestamps, seconds.
        K: (3, 3) intrinsics.
        motion: the body's 6-DOF estimate (:func:`estimate_monocular_motion`).
        body: the body index.
        feature_rows: (M,) rows of the features in the full tracks.
        config: the parameters.

    Returns:
        ``(motion, info)``: the refined ``BodyMotion`` (or ``motion`` unchanged) and a
        dict with ``one_dof`` (the chosen kind or None) and the RMS of each model.

    Raises:
        ValueError: on malformed input.
    """
    uv = np.asarray(uv, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool) & np.all(np.isfinite(uv), axis=2)
    K = np.asarray(K, dtype=np.float64)
    rows = np.asarray(feature_rows, dtype=np.int64)
    if not isinstance(motion, BodyMotion):
        raise ValueError(f"motion: expected a BodyMotion, got {type(motion).__name__}")
    if uv.ndim != 3 or uv.shape[:2] != valid.shape or rows.shape != (uv.shape[0],):
        raise ValueError(
            f"uv, valid, feature_rows: expected (M, T, 2), (M, T), (M,), got {uv.shape}, "
            f"{valid.shape}, {rows.shape}"
        )
    info: dict = {"one_dof": None}
    num_t = uv.shape[1]
    keep0 = valid[:, 0]
    if keep0.sum() < config.min_features or num_t < 3:
        return motion, info
    base = motion
    if not motion.ok:
        relaxed = dataclasses.replace(
            config, min_parallax_px=config.one_dof_init_parallax_px, one_dof=False
        )
        # Over the frames where at least half of the first-frame features are seen (a
        # flap that turns over loses them all, and then no key frame set reconstructs).
        seen = np.sum(valid & valid[:, :1], axis=0)
        cut = int(np.max(np.flatnonzero(seen >= max(config.min_features, 0.5 * seen[0])))) + 1
        cut = max(cut, min(num_t, 3))
        base, _ = estimate_monocular_motion(
            uv[:, :cut], valid[:, :cut], t[:cut], K, body=body, feature_rows=rows, config=relaxed
        )
        if base.ok and cut < num_t:
            poses = np.full((num_t, 4, 4), np.nan)
            poses[:cut] = base.poses
            base = dataclasses.replace(base, poses=poses)
    f_scale = 1.0
    rms6 = _motion_reprojection(K, motion, uv, valid, rows, f_scale) if motion.ok else np.inf
    info["rms_free_px"] = rms6
    depth_of = (
        {int(r): float(p[2]) for r, p in zip(base.feature_rows, base.points, strict=True)}
        if base.ok
        else {}
    )
    inits = _one_dof_inits(base, depth_of, rows[keep0], K, uv[keep0], valid[keep0])
    fits = {}
    for kind, a, c, q, depths_k in inits:
        starts = config.one_dof_starts if kind == "revolute" else (1.0,)
        for s in starts:
            try:
                f = fit_one_dof_motion(
                    K,
                    uv[keep0],
                    valid[keep0],
                    kind=kind,
                    depths=depths_k,
                    axis=a,
                    point=c,
                    q=s * q,
                    max_nfev=config.one_dof_nfev,
                    min_points_per_frame=config.min_points_per_frame,
                )
            except ValueError:
                continue
            if kind not in fits or f.median_feature_rms_px < fits[kind].median_feature_rms_px:
                fits[kind] = f
    for kind, f in fits.items():
        info[f"rms_{kind}_px"] = f.median_feature_rms_px
    if "revolute" in fits:
        f = fits["revolute"]
        centre = np.median(f.points, axis=0)
        r = centre - f.point
        info["revolute_radius"] = float(np.linalg.norm(r - (r @ f.axis) * f.axis))
        info["extent"] = float(2 * np.quantile(np.linalg.norm(f.points - centre, axis=1), 0.9))
        info["revolute_angle_deg"] = float(np.degrees(np.nanmax(np.abs(f.q))))
    if not fits:
        return motion, info
    rev, pri = fits.get("revolute"), fits.get("prismatic")
    best = pri
    if rev is not None:
        clearly = pri is None or (
            rev.median_feature_rms_px < config.one_dof_revolute_margin * pri.median_feature_rms_px
        )
        # On a near tie the revolute model must turn visibly (>= one_dof_min_angle)
        # about an axis near the body (no farther than the body's own extent): a circle
        # of a larger radius through a few degrees is a slide.
        near_tie = (
            pri is not None
            and rev.median_feature_rms_px < pri.median_feature_rms_px
            and info["revolute_angle_deg"] >= np.degrees(config.one_dof_min_angle)
            and info["revolute_radius"] <= info["extent"]
        )
        if clearly or near_tie:
            best = rev
    limit = max(config.one_dof_max_rms_px, config.one_dof_max_rms_ratio * rms6)
    if not np.isfinite(limit):
        limit = config.one_dof_max_rms_px
    if best.median_feature_rms_px > limit:
        return motion, info
    info["one_dof"] = best.kind
    others = ", ".join(f"{k} {v.median_feature_rms_px:.2f} px" for k, v in sorted(fits.items()))
    return BodyMotion(
        body=body,
        feature_rows=rows[keep0],
        points=best.points,
        poses=best.poses(),
        scale_known=False,
        ok=True,
        message=(
            f"one-dof ({best.kind}) motion relative to the static camera, "
            f"{int(keep0.sum())} features; median per-feature reprojection RMS: {others}, "
            "free 6-DOF " + (f"{rms6:.2f} px" if np.isfinite(rms6) else f"none ({motion.message})")
        ),
    ), info


# --------------------------------------------------------------------------- the pipeline


def _failed(body, rows, num_t, message, *, static=False) -> BodyMotion:
    poses = np.tile(np.eye(4), (num_t, 1, 1)) if static else np.full((num_t, 4, 4), np.nan)
    return BodyMotion(
        body=body,
        feature_rows=rows,
        points=np.full((rows.shape[0], 3), np.nan),
        poses=poses,
        scale_known=False,
        ok=False,
        message=message,
    )


def _static(body, rows, uv, valid, K, num_t, config) -> BodyMotion:
    """A body that does not move in the image: identity motion, depth unobservable.

    A static camera sees a static body from one viewpoint only, so its structure has no
    parallax at all. Its motion is still known (the identity, which is what a joint to it
    needs), and every point lies on its viewing ray; the points are placed on their rays
    at depth 1 (the gauge of every monocular body: mean depth 1), which reprojects them
    exactly and keeps them at the scale of the other bodies' reconstructions.
    """
    keep = valid[:, 0]
    x = _normalize(K, uv[keep, 0])
    points = np.c_[x, np.ones(len(x))]
    return BodyMotion(
        body=body,
        feature_rows=rows[keep],
        points=points,
        poses=np.tile(np.eye(4), (num_t, 1, 1)),
        scale_known=False,
        ok=True,
        message=(
            f"static: the median feature motion stays below {config.static_motion_px} px; "
            "identity motion, depth not observable from a static camera "
            f"({len(points)} points on their rays at depth 1)"
        ),
    )


def _two_view(K, x0, x1, threshold_px):
    """Essential matrix, relative pose and inlier mask between normalized point sets."""
    f = 0.5 * (K[0, 0] + K[1, 1])
    E, mask = cv2.findEssentialMat(
        x0,
        x1,
        focal=1.0,
        pp=(0.0, 0.0),
        method=cv2.RANSAC,
        prob=0.999,
        threshold=threshold_px / f,
    )
    if E is None or E.shape != (3, 3):
        if E is not None and E.shape[0] > 3 and E.shape[0] % 3 == 0:
            E = E[:3]
        else:
            return None
    n, R, tvec, mask2 = cv2.recoverPose(E, x0, x1, focal=1.0, pp=(0.0, 0.0), mask=mask.copy())
    inl = mask2.ravel() > 0
    return R, tvec.ravel(), inl


def rotation_only_residual(K, uv_k, valid_k) -> np.ndarray:
    """How well a pure rotation about the camera centre explains each key frame.

    Fits the rotation between the first-frame and key-frame bearing vectors
    (closed form) and returns the root-median-square reprojection error per key
    frame (robust to a few bad tracks; NaN for
    key frame 0 and where fewer than 3 features are shared). A pure rotation has
    no parallax, so this error is the parallax available for triangulation
    (plus the tracking noise, about ``2 sigma`` RMS for noise ``sigma`` per frame).

    Args:
        K: (3, 3) intrinsics.
        uv_k: (M, V, 2) pixels in the key frames.
        valid_k: (M, V) bool.

    Returns:
        (V,) RMS residuals, pixels.
    """
    out = np.full(uv_k.shape[1], np.nan)

    def bearings(x):
        b = np.c_[x, np.ones(len(x))]
        return b / np.linalg.norm(b, axis=1, keepdims=True)

    for i in range(1, uv_k.shape[1]):
        c = valid_k[:, 0] & valid_k[:, i]
        if c.sum() < 3:
            continue
        b0 = bearings(_normalize(K, uv_k[c, 0]))
        bi = bearings(_normalize(K, uv_k[c, i]))
        U, _, Vt = np.linalg.svd(b0.T @ bi)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
        R = Vt.T @ D @ U.T
        pr = _project(K, b0 @ R.T)
        out[i] = float(np.sqrt(np.median(np.sum((pr - uv_k[c, i]) ** 2, axis=1))))
    return out


def _init_essential(K, uv_k, valid_k, n0, config, homography=False):
    """Two-view start: frame 0 and the key frame with most parallax sharing most features."""
    num_k = uv_k.shape[1]
    m = uv_k.shape[0]
    common0 = valid_k & valid_k[:, :1]
    shared = common0.sum(axis=0)
    med = np.nan_to_num(rotation_only_residual(K, uv_k, valid_k), nan=0.0)
    eligible = (shared >= max(config.min_features, 0.5 * n0)) & (np.arange(num_k) > 0)
    if not np.any(eligible):
        eligible = (shared >= config.min_features) & (np.arange(num_k) > 0)
    if not np.any(eligible):
        return None
    k1 = int(np.argmax(np.where(eligible, med, -1.0)))
    both = common0[:, k1]
    x0 = _normalize(K, uv_k[both, 0])
    x1 = _normalize(K, uv_k[both, k1])
    if homography:
        candidates = _homography_motions(x0, x1, K, config.essential_threshold_px)
    else:
        two = _two_view(K, x0, x1, config.essential_threshold_px)
        candidates = [] if two is None else [two]
    best = None
    for R1, t1, inl in candidates:
        if inl.sum() < config.min_features:
            continue
        key_poses = np.full((num_k, 4, 4), np.nan)
        key_poses[0] = np.eye(4)
        key_poses[k1] = np.eye(4)
        key_poses[k1, :3, :3] = R1
        key_poses[k1, :3, 3] = t1
        structure = np.full((m, 3), np.nan)
        idx = np.flatnonzero(both)[inl]
        pair = np.zeros_like(valid_k)
        pair[idx, 0] = True
        pair[idx, k1] = True
        structure[idx] = _triangulate_many(K, key_poses, uv_k, pair, idx)
        n_good = int(np.all(np.isfinite(structure), axis=1).sum())
        if n_good >= config.min_features and (best is None or n_good > best[0]):
            best = (n_good, key_poses, structure)
    return None if best is None else (best[1], best[2])


def _init_homography(K, uv_k, valid_k, n0, config):
    """Two-view start from a homography (near-planar bodies, where E is degenerate)."""
    return _init_essential(K, uv_k, valid_k, n0, config, homography=True)


def _homography_motions(x0, x1, K, threshold_px):
    """Candidate (R, t, inliers) from the decomposition of the homography x1 ~ H x0."""
    f = 0.5 * (K[0, 0] + K[1, 1])
    if len(x0) < 4:
        return []
    H, mask = cv2.findHomography(x0, x1, cv2.RANSAC, threshold_px / f)
    if H is None:
        return []
    inl = mask.ravel() > 0
    n, Rs, ts, _ = cv2.decomposeHomographyMat(H, np.eye(3))
    # The translation of a homography is t/d (plane distance d): scale is set later.
    return [(Rs[i], ts[i].ravel(), inl) for i in range(n)]


def _init_flat(K, uv_k, valid_k, n0, config):
    """Low-parallax start: the first-frame features on the plane z = 1."""
    num_k = uv_k.shape[1]
    structure = np.full((uv_k.shape[0], 3), np.nan)
    seen = valid_k[:, 0]
    structure[seen] = np.c_[_normalize(K, uv_k[seen, 0]), np.ones(seen.sum())]
    key_poses = np.full((num_k, 4, 4), np.nan)
    key_poses[0] = np.eye(4)
    return key_poses, structure


def _complete(K, uv_k, valid_k, key_poses, structure, config):
    """Adds the missing key frames by PnP (nearest first) and triangulates new features."""
    key_poses = key_poses.copy()
    structure = structure.copy()
    num_k = uv_k.shape[1]
    f = 0.5 * (K[0, 0] + K[1, 1])
    done = np.flatnonzero(np.all(np.isfinite(key_poses), axis=(1, 2)))
    todo = sorted(set(range(num_k)) - set(done.tolist()), key=lambda i: np.min(np.abs(done - i)))
    for i in todo:
        known = np.all(np.isfinite(structure), axis=1) & valid_k[:, i]
        if known.sum() < 6:
            continue
        done = np.flatnonzero(np.all(np.isfinite(key_poses), axis=(1, 2)))
        near = done[np.argmin(np.abs(done - i))]
        rvec0 = cv2.Rodrigues(key_poses[near, :3, :3])[0]
        tvec0 = key_poses[near, :3, 3].reshape(3, 1).copy()
        okp, rvec, tvec, inliers = cv2.solvePnPRansac(
            structure[known].astype(np.float64),
            _normalize(K, uv_k[known, i]).astype(np.float64),
            np.eye(3),
            None,
            rvec0,
            tvec0,
            useExtrinsicGuess=True,
            iterationsCount=200,
            reprojectionError=config.essential_threshold_px / f,
            confidence=0.999,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        if not okp or inliers is None or len(inliers) < 6:
            continue
        key_poses[i] = np.eye(4)
        key_poses[i, :3, :3] = cv2.Rodrigues(rvec)[0]
        key_poses[i, :3, 3] = tvec.ravel()
        missing = np.flatnonzero(~np.all(np.isfinite(structure), axis=1))
        if len(missing):
            structure[missing] = _triangulate_many(K, key_poses, uv_k, valid_k, missing)
    return key_poses, structure


def _adjust(K, uv_k, valid_k, key_poses, structure, config, *, max_nfev=None, passes=2):
    """Bundle adjustment at mean depth 1 with ``passes - 1`` outlier-removal passes.

    Returns ``(key_poses, structure, obs_ok, ba_result, initial_rms)`` or None
    when fewer than ``min_features`` points are left.
    """
    key_poses = key_poses.copy()
    structure = structure.copy()
    good_k = np.flatnonzero(np.all(np.isfinite(key_poses), axis=(1, 2)))
    if len(good_k) < 2:
        return None
    obs_ok = np.zeros_like(valid_k)
    obs_ok[:, good_k] = valid_k[:, good_k]
    finite = np.all(np.isfinite(structure), axis=1)
    mean_depth = float(np.mean(structure[finite, 2])) if np.any(finite) else 0.0
    if mean_depth <= 0:
        return None
    structure /= mean_depth
    key_poses[:, :3, 3] /= mean_depth
    initial_rms = None
    ba = None
    for _ in range(passes):
        pts = np.flatnonzero(np.all(np.isfinite(structure), axis=1) & (obs_ok.sum(axis=1) >= 2))
        if len(pts) < config.min_features:
            return None
        jj, kk = np.nonzero(obs_ok[pts][:, good_k])
        ba = bundle_adjust(
            K,
            key_poses[good_k],
            structure[pts],
            kk,
            jj,
            uv_k[pts[jj], good_k[kk]],
            loss=config.ba_loss,
            f_scale_px=config.ba_f_scale_px,
            max_nfev=config.ba_max_nfev if max_nfev is None else max_nfev,
            gauge_mean_depth=1.0,
        )
        if initial_rms is None:
            initial_rms = ba.initial_rms
        key_poses[good_k] = ba.poses
        structure[pts] = ba.points
        bad = ba.residuals > config.outlier_px
        if not np.any(bad):
            break
        obs_ok[pts[jj[bad]], good_k[kk[bad]]] = False
        drop = pts[obs_ok[pts].sum(axis=1) < 2]
        structure[drop] = np.nan
    # Cheirality and plausibility: a reconstruction with many points behind a
    # camera, or spread far in depth, is a degenerate fit of low-parallax data.
    pts = np.flatnonzero(np.all(np.isfinite(structure), axis=1))
    depth_k = (
        np.einsum("kij,mj->mki", key_poses[good_k, :3, :3], structure[pts])[..., 2]
        + key_poses[good_k, 2, 3][None, :]
    )
    behind = np.any((depth_k <= config.min_depth) & obs_ok[pts][:, good_k], axis=1)
    if behind.mean() > config.max_behind_share:
        return None
    structure[pts[behind]] = np.nan
    finite = np.all(np.isfinite(structure), axis=1)
    if finite.sum() < config.min_features:
        return None
    z = structure[finite, 2]
    if np.std(z) / np.mean(z) > config.max_depth_spread:
        return None
    return key_poses, structure, obs_ok, ba, initial_rms


def estimate_monocular_motion(
    uv,
    valid,
    t,
    K,
    *,
    body: int,
    feature_rows,
    config: MonocularConfig = MonocularConfig(),
) -> tuple[BodyMotion, dict]:
    """Monocular structure (up to scale) and per-frame motion of one rigid body.

    Args:
        uv: (M, T, 2) the body's feature pixels (NaN where invalid).
        valid: (M, T) bool.
        t: (T,) timestamps, seconds.
        K: (3, 3) intrinsics.
        body: the body index, copied into the result.
        feature_rows: (M,) rows of these features in the full ``FeatureTracks``.
        config: the parameters.

    Returns:
        ``(motion, info)``: a ``BodyMotion`` with ``scale_known=False`` (structure
        at mean depth 1, poses NaN where a frame could not be filtered; only the
        features that were reconstructed are kept), and a dict of diagnostics
        (``keyframes``, ``ba_initial_rms``, ``ba_final_rms``, ``scale``: the factor
        applied to fix the gauge). ``ok=False`` with a message for fewer than
        ``min_features`` features, too little parallax or a failed reconstruction. A
        static body (median feature motion below ``static_motion_px``) is ok with
        identity poses and its first-frame points on their viewing rays at depth 1:
        its depth is not observable from a static camera (no minimum feature count:
        no reconstruction is needed).

    Raises:
        ValueError: on malformed input.
    """
    uv = np.asarray(uv, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    t = np.asarray(t, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    rows = np.asarray(feature_rows, dtype=np.int64)
    if uv.ndim != 3 or uv.shape[2] != 2:
        raise ValueError(f"uv: expected shape (M, T, 2), got {uv.shape}")
    m, num_t, _ = uv.shape
    if valid.shape != (m, num_t):
        raise ValueError(f"valid: expected shape {(m, num_t)}, got {valid.shape}")
    if t.shape != (num_t,):
        raise ValueError(f"t: expected shape ({num_t},), got {t.shape}")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"K: expected a finite (3, 3) matrix, got shape {K.shape}")
    if rows.shape != (m,):
        raise ValueError(f"feature_rows: expected shape ({m},), got {rows.shape}")
    if num_t == 0:
        raise ValueError("uv: expected at least one frame, got 0")
    valid = valid & np.all(np.isfinite(uv), axis=2)
    info: dict = {"keyframes": np.zeros(0, np.int64)}
    n0 = int(valid[:, 0].sum())

    # Static body? (median over features, so a few bad tracks do not make it move)
    disp = np.where(valid & valid[:, :1], np.linalg.norm(uv - uv[:, :1], axis=2), np.nan)
    counts = np.sum(valid & valid[:, :1], axis=0)
    med_disp = np.zeros(num_t)
    has = counts > 0
    med_disp[has] = np.nanmedian(disp[:, has], axis=0)
    if n0 > 0 and np.max(med_disp) < config.static_motion_px:
        return _static(body, rows, uv, valid, K, num_t, config), info
    if n0 < config.min_features:
        return _failed(
            body,
            rows,
            num_t,
            f"{n0} features in the first frame, at least {config.min_features} are needed "
            "for monocular shape and motion",
        ), info

    # The key-frame threshold, lowered for a body that moves little in the image.
    mean_disp = np.zeros(num_t)
    mean_disp[has] = np.nanmean(disp[:, has], axis=0)
    peak = float(np.max(mean_disp))
    motion_px = min(
        config.keyframe_motion_px,
        max(config.min_keyframe_motion_px, peak / (int(config.min_keyframes) - 1)),
    )
    info["keyframe_motion_px"] = motion_px
    keys = select_keyframes(
        uv,
        valid,
        motion_px=motion_px,
        min_common=config.min_features,
        max_keyframes=config.max_keyframes,
    )
    info["keyframes"] = keys
    if len(keys) < 2:
        return _failed(
            body,
            rows,
            num_t,
            f"too little motion: the features never move {motion_px:.3g} px on "
            "average, one key frame only",
        ), info
    uv_k = uv[:, keys]
    valid_k = valid[:, keys]
    num_k = len(keys)
    parallax = rotation_only_residual(K, uv_k, valid_k)
    info["parallax_px"] = parallax
    if not np.nanmax(parallax, initial=0.0) >= config.min_parallax_px:
        return _failed(
            body,
            rows,
            num_t,
            f"too little parallax: a rotation about the camera centre explains the motion "
            f"within {np.nanmax(parallax, initial=0.0):.2f} px (needs "
            f"{config.min_parallax_px} px); the depth is not observable",
        ), info

    # Three initialisations, each completed by PnP and bundle adjusted; the one
    # with the lower robust cost per observation wins among those that pass the
    # cheirality and depth-spread checks. The essential matrix is the thesis's
    # way; the homography is for near-planar bodies (where the essential matrix
    # is degenerate); the "flat" start (all first-frame points at depth 1) is the
    # fallback for low parallax.
    candidates = []
    for name, init in (
        ("essential", _init_essential),
        ("homography", _init_homography),
        ("flat", _init_flat),
    ):
        start = init(K, uv_k, valid_k, n0, config)
        if start is None:
            continue
        key_poses, structure = _complete(K, uv_k, valid_k, *start, config)
        fit = _adjust(
            K,
            uv_k,
            valid_k,
            key_poses,
            structure,
            config,
            max_nfev=config.ba_candidate_nfev,
            passes=1,
        )
        if fit is not None:
            candidates.append((fit[3].cost / max(len(fit[3].residuals), 1), name, fit))
    if not candidates:
        return _failed(
            body,
            rows,
            num_t,
            f"fewer than {config.min_features} features could be reconstructed from "
            f"{num_k} key frames",
        ), info
    candidates.sort(key=lambda c: c[0])
    _, info["initialisation"], fit = candidates[0]
    # Full adjustment (with outlier removal) of the winner only.
    full = _adjust(K, uv_k, valid_k, fit[0], fit[1], config)
    key_poses, structure, obs_ok, ba, initial_rms = fit if full is None else full
    initial_rms = fit[4]
    info["ba_initial_rms"] = initial_rms
    info["ba_final_rms"] = ba.final_rms
    info["ba_residuals"] = ba.residuals
    keep = np.all(np.isfinite(structure), axis=1) & (obs_ok.sum(axis=1) >= 2)
    depth = structure[keep, 2]
    if np.mean(depth) <= 0:
        return _failed(body, rows, num_t, "the reconstruction lies behind the camera"), info
    scale = 1.0 / float(np.mean(depth))
    info["scale"] = scale
    structure *= scale
    key_poses[:, :3, 3] *= scale
    info["keyframe_poses"] = key_poses

    # EKF through every frame with the structure fixed.
    poses, share = run_ekf(K, structure[keep], uv[keep], valid[keep], t, config=config)
    kept = np.flatnonzero(keep)
    good = share >= 0.5
    kept = kept[good]
    if len(kept) < config.min_features:
        return _failed(
            body,
            rows,
            num_t,
            f"only {len(kept)} features are consistent with a rigid motion, at least "
            f"{config.min_features} are needed",
        ), info
    missing = int(np.sum(~np.all(np.isfinite(poses), axis=(1, 2))))
    message = (
        f"{len(kept)} of {m} features reconstructed from {num_k} key frames, "
        f"BA rms {ba.final_rms:.2f} px"
    )
    if missing:
        message += f"; no pose in {missing} of {num_t} frames"
    return BodyMotion(
        body=body,
        feature_rows=rows[kept],
        points=structure[kept],
        poses=poses,
        scale_known=False,
        ok=True,
        message=message,
    ), info
