"""The six push/pull primitives of the relational planner (thesis section 11.2).

The thesis's action atom ``A(L, alpha)`` pushes or pulls a link ``L`` either
along its major axes or at forty-five degrees to them: six actions. This module
turns the 3-D points of one perceived link into those six actions as
:class:`~perception.evidence.PushCommand` values for the push controller.

Geometry (all world frame, metres):

* The link lies on the table. Its points are projected onto the table plane and
  the principal axes of the projection are its *major* and *minor* axes (PCA of
  the robust inliers; points far from the median are dropped as outliers).
* A *push* moves the link away from the arm (the arm stands at ``arm_position_W``,
  by default the world origin); a *pull*, made with a fingertip and no gripper,
  moves it toward the arm, so the fingertip goes to the link's far side.
* The contact point is on the link's boundary on the side opposite the motion
  direction, on the line through the link centre along the direction (a robust
  low quantile of the points in a band around that line), lifted to fingertip
  height above the table. It is the point on the link the fingertip touches; the
  fingertip *centre* sits one fingertip radius further back (the controller's job).
* A *pull* first looks for a **hook**: a handle on the link that the fingertip can get
  behind from above (:func:`find_hook`). A place is a hook when the fingertip sphere fits
  there (no link point within its radius plus a clearance), the vertical column above it
  is free (the fingertip descends into it), it is well above the table, and link points
  lie both just ahead of it along the pull (the bar it pulls on) and behind it (the face
  the handle stands on). Then the fingertip's pre-push point is the middle of that gap
  and the pull drags the bar toward the arm: a drawer or a refrigerator door opens. A
  pull on a link without a hook goes to the link's far side as above.

Pure numpy and scipy: no pydrake here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter
from scipy.spatial import cKDTree

from perception.evidence import PushCommand

__all__ = [
    "ACTIONS",
    "Hook",
    "LinkAxes",
    "PushPrimitiveConfig",
    "find_hook",
    "link_axes_in_plane",
    "push_primitive",
    "push_primitives",
]

#: The six action names, in the order :func:`push_primitives` returns them.
ACTIONS = (
    "push_major",
    "push_minor",
    "push_diag",
    "pull_major",
    "pull_minor",
    "pull_diag",
)


@dataclass(frozen=True, kw_only=True)
class PushPrimitiveConfig:
    """Parameters of the push primitives.

    Fields:
        distance: how far each action moves the contact point past first touch, m.
        max_force: the contact-force cap put on each command, N.
        min_contact_height: lowest height of the contact point above the table, m
            (a 15 mm fingertip sphere centred here clears the table by 0.5 mm:
            the planar objects are only 8-12 mm thick).
        contact_height_fraction: where the contact is between the link's bottom (0) and
            top (1) above the table near the contact (used when that is above
            ``min_contact_height``); a raised link (a flap, a screen) is touched on
            itself, not below it.
        contact_depth: the link's bottom and top at the contact are those of its points
            within this distance of the boundary along the direction (a tilted screen's
            or a stapler arm's far end is higher than its near end), m.
        outlier_factor: points farther from the in-plane median than this many
            times the median distance are outliers (dropped before the PCA).
        band_half_width: half width of the band around the line through the link
            centre in which the boundary is searched, m.
        boundary_quantile: the quantile of the band points' coordinates along the
            direction taken as the boundary (robust to a few outliers).
        min_band_points: fewer points than this in the band widen the band to all points.
        hooks: pulls look for a hook (a handle to get behind) before the far side.
        fingertip_radius: radius of the fingertip sphere, m (the push controller's).
        hook_clearance: free space the sphere needs around it in a hook, m.
        hook_grid: spacing of the candidate sphere centres searched for a hook, m.
        hook_min_height: lowest height of the sphere's bottom above the table in a hook,
            m (a flat link lying on the table has no handle to get behind).
        hook_reach: the bar must lie within this distance ahead of the sphere's surface
            along the pull, and the face within ``hook_depth`` behind it, m.
        hook_depth: see ``hook_reach``, m.
        hook_min_points: fewer bar or face points than this in front of or behind the
            sphere is no hook.
        pre_push_offset: the push controller's gap between the fingertip and the contact
            at its pre-push pose, m: a hook's contact point is put this far (plus one
            radius) ahead of the gap's middle, so that the controller's pre-push point is
            the middle of the gap.
    """

    distance: float = 0.05
    max_force: float = 15.0
    min_contact_height: float = 0.0155
    contact_height_fraction: float = 0.5
    contact_depth: float = 0.03
    outlier_factor: float = 3.0
    band_half_width: float = 0.01
    boundary_quantile: float = 0.02
    min_band_points: int = 3
    hooks: bool = True
    fingertip_radius: float = 0.015
    hook_clearance: float = 0.003
    hook_grid: float = 0.004
    hook_min_height: float = 0.03
    hook_reach: float = 0.01
    hook_depth: float = 0.06
    hook_min_points: int = 3
    pre_push_offset: float = 0.015

    def __post_init__(self):
        for name in (
            "fingertip_radius",
            "hook_clearance",
            "hook_grid",
            "hook_min_height",
            "hook_reach",
            "hook_depth",
            "pre_push_offset",
            "distance",
            "max_force",
            "min_contact_height",
            "contact_height_fraction",
            "contact_depth",
            "outlier_factor",
            "band_half_width",
        ):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a finite positive value, got {value}")
        if not 0.0 <= float(self.boundary_quantile) < 0.5:
            raise ValueError(
                f"boundary_quantile: expected a value in [0, 0.5), got {self.boundary_quantile}"
            )
        if int(self.min_band_points) < 1:
            raise ValueError(f"min_band_points: expected >= 1, got {self.min_band_points}")
        if int(self.hook_min_points) < 1:
            raise ValueError(f"hook_min_points: expected >= 1, got {self.hook_min_points}")


@dataclass(frozen=True)
class LinkAxes:
    """A link's footprint on the table plane.

    Fields:
        centre_W: (3,) centre of the inlier points projected on the table plane, m.
        major_W: (3,) unit major axis in the table plane, signed to point away from the arm.
        minor_W: (3,) unit minor axis in the table plane, signed to point away from the arm.
        normal_W: (3,) unit table normal.
        extents: (2,) standard deviations of the inliers along the major and minor axes, m.
        height: the link's top above the table (a high quantile of the inliers), m.
        bottom: the link's bottom above the table (a low quantile of the inliers), m.
        inliers: (N,) bool mask of the points used.
    """

    centre_W: np.ndarray
    major_W: np.ndarray
    minor_W: np.ndarray
    normal_W: np.ndarray
    extents: np.ndarray
    height: float
    bottom: float
    inliers: np.ndarray


def _check_vector(name: str, value, *, unit: bool) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: expected a finite 3-vector, got {value!r}")
    if unit:
        n = float(np.linalg.norm(v))
        if n < 1e-12:
            raise ValueError(f"{name}: expected a non-zero vector, got {value!r}")
        v = v / n
    return v


def _check_points(points_W) -> np.ndarray:
    try:
        p = np.asarray(points_W, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"points_W: cannot convert to a float array: {e}") from e
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_W: expected shape (N, 3), got {p.shape}")
    if p.shape[0] < 3:
        raise ValueError(f"points_W: expected at least 3 points, got {p.shape[0]}")
    if not np.all(np.isfinite(p)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(p), axis=1)))
        raise ValueError(f"points_W: expected finite values, got {bad} rows with NaN or inf")
    return p


def _plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane orthogonal to ``normal`` (x-ish first)."""
    seed = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = seed - normal * float(seed @ normal)
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    return a, b


def link_axes_in_plane(
    points_W,
    *,
    table_normal_W=(0.0, 0.0, 1.0),
    table_point_W=(0.0, 0.0, 0.0),
    arm_position_W=(0.0, 0.0, 0.0),
    config: PushPrimitiveConfig | None = None,
) -> LinkAxes:
    """Finds a link's centre and principal axes on the table plane.

    Args:
        points_W: (N, 3) points of the link in the world frame, m (N >= 3).
        table_normal_W: the table's normal (normalized here).
        table_point_W: any point on the table plane, m.
        arm_position_W: the arm base position, m; the axes are signed away from it.
        config: the primitive parameters (outlier rejection, height quantile).

    Returns:
        The :class:`LinkAxes`.

    Raises:
        ValueError: fewer than 3 points, NaN or inf, a bad normal, or all points
            at the same place on the table plane (no axes).
    """
    config = config or PushPrimitiveConfig()
    p = _check_points(points_W)
    n = _check_vector("table_normal_W", table_normal_W, unit=True)
    o = _check_vector("table_point_W", table_point_W, unit=False)
    arm = _check_vector("arm_position_W", arm_position_W, unit=False)
    a, b = _plane_basis(n)
    rel = p - o
    xy = np.stack([rel @ a, rel @ b], axis=1)
    heights = rel @ n

    median = np.median(xy, axis=0)
    dist = np.linalg.norm(xy - median, axis=1)
    scale = float(np.median(dist))
    if scale < 1e-9:
        # Over half the points coincide in the plane: the spread must come from the rest.
        scale = float(np.max(dist))
    if scale < 1e-9:
        raise ValueError(
            "points_W: all points project onto the same place on the table plane; "
            "expected a link with an extent in the plane"
        )
    inliers = dist <= config.outlier_factor * scale
    if np.count_nonzero(inliers) < 3:
        inliers = np.ones(len(xy), dtype=bool)
    q = xy[inliers]
    centre = q.mean(axis=0)
    _, s, vt = np.linalg.svd(q - centre, full_matrices=False)
    e1 = vt[0]
    e2 = np.array([-e1[1], e1[0]])
    extents = s / np.sqrt(max(len(q), 1))
    if extents[0] < 1e-9:
        raise ValueError(
            "points_W: the inlier points coincide on the table plane; "
            "expected a link with an extent in the plane"
        )

    away = centre - np.array([(arm - o) @ a, (arm - o) @ b])
    if np.linalg.norm(away) < 1e-9:
        away = np.array([1.0, 0.0])
    if e1 @ away < 0:
        e1 = -e1
    if e2 @ away < 0:
        e2 = -e2

    def lift(v2):
        return v2[0] * a + v2[1] * b

    height = float(np.quantile(heights[inliers], 0.98))
    bottom = float(np.quantile(heights[inliers], 0.02))
    return LinkAxes(
        centre_W=o + lift(centre),
        major_W=lift(e1),
        minor_W=lift(e2),
        normal_W=n,
        extents=extents,
        height=height,
        bottom=bottom,
        inliers=inliers,
    )


@dataclass(frozen=True)
class Hook:
    """A place behind a handle where the fingertip sphere fits to pull (see :func:`find_hook`).

    Fields:
        centre_W: (3,) the sphere centre in the middle of the gap, world frame, m.
        gap: free length of the gap along the pull at that place (the centre can move this
            much along the pull and still fit), m.
        bar_points: link points just ahead of the sphere along the pull (the bar).
    """

    centre_W: np.ndarray
    gap: float
    bar_points: int


def _box_counts(points: np.ndarray, centres: np.ndarray, half: np.ndarray) -> np.ndarray:
    """How many ``points`` lie in the axis-aligned box of half sizes ``half`` at each centre."""
    scale = float(half.min()) / half
    tree = cKDTree(points * scale)
    return np.asarray(
        tree.query_ball_point(centres * scale, float(half.min()), p=np.inf, return_length=True)
    )


def find_hook(
    points_W,
    direction_W,
    *,
    table_normal_W=(0.0, 0.0, 1.0),
    table_point_W=(0.0, 0.0, 0.0),
    obstacles_W=None,
    config: PushPrimitiveConfig | None = None,
) -> Hook | None:
    """Looks for a handle on a link that the fingertip can hook from above to pull it.

    Candidate sphere centres on a grid (``config.hook_grid``) over the link's bounding box
    are kept when (a) no link point is within the fingertip radius plus the clearance,
    (b) no link point within that distance horizontally is higher than the centre (the
    fingertip descends into the place from above), (c) the sphere's bottom is at least
    ``hook_min_height`` above the table, and (d) at least ``hook_min_points`` link points
    lie just ahead of the sphere along the pull (within ``hook_reach`` of its surface) and
    behind it (within ``hook_depth``), in a band of 0.7 radii across and up and down. Of
    the places kept with at least half the most bar points ahead, the one nearest their
    middle (across the pull and in height) is chosen, moved to the middle of its gap
    along the pull.

    Args:
        points_W: (N, 3) points of the link, world frame, m (dense surface samples work
            best: a gap in sparse points can look like a place for the sphere).
        direction_W: the pull direction (projected onto the table plane here).
        table_normal_W: the table's normal.
        table_point_W: a point on the table plane, m.
        obstacles_W: optional (M, 3) points of everything else seen (the other links):
            tests (a) and (b) count them too, so the sphere neither sits in them nor
            descends through them (an open drawer above the handle of the one below);
            the bar and the face (d) are the link's own points.
        config: the primitive parameters (fingertip radius, hook tolerances).

    Returns:
        The :class:`Hook`, or None when the link has none for this direction.

    Raises:
        ValueError: bad points, or a direction that is not finite or is along the normal.
    """
    config = config or PushPrimitiveConfig()
    p = _check_points(points_W)
    n = _check_vector("table_normal_W", table_normal_W, unit=True)
    o = _check_vector("table_point_W", table_point_W, unit=False)
    d = _check_vector("direction_W", direction_W, unit=False)
    d = d - n * float(d @ n)
    if np.linalg.norm(d) < 1e-9:
        raise ValueError(
            f"direction_W: expected a direction along the table plane, got {direction_W!r}"
        )
    d = d / np.linalg.norm(d)
    side = np.cross(n, d)

    def to_local(q: np.ndarray) -> np.ndarray:
        rel = q - o
        return np.stack([rel @ d, rel @ side, rel @ n], axis=1)

    local = to_local(p)
    r = config.fingertip_radius
    free = r + config.hook_clearance
    z_lo = config.hook_min_height + r
    lo = local.min(axis=0)
    hi = local.max(axis=0)
    if hi[2] < z_lo:
        return None
    # Everything that blocks the sphere: the link and the obstacles near its box.
    solid = local
    if obstacles_W is not None:
        q = np.asarray(obstacles_W, dtype=float)
        if q.ndim != 2 or q.shape[1] != 3:
            raise ValueError(f"obstacles_W: expected an (M, 3) array, got shape {q.shape}")
        q = to_local(q[np.isfinite(q).all(axis=1)])
        near = np.all((q[:, :2] >= lo[:2] - free) & (q[:, :2] <= hi[:2] + free), axis=1)
        solid = np.vstack([local, q[near]])
    g = config.hook_grid
    # At most about 100,000 candidates: coarsen the grid for a very large link.
    extent = np.maximum(hi - np.array([lo[0], lo[1], z_lo]), g)
    g = max(g, float(np.cbrt(np.prod(extent) / 1e5)))
    ns = int(np.floor((hi[0] - lo[0]) / g)) + 1
    nt = int(np.floor((hi[1] - lo[1]) / g)) + 1
    zs = np.arange(z_lo, hi[2] + g / 2, g)
    # (b) the highest link point within `free` horizontally of each column: the highest
    # point per grid cell, then the largest over a disc of cells (one cell of slack).
    cells = np.floor((solid[:, :2] - lo[:2]) / g + 0.5).astype(int)
    cells = np.clip(cells, 0, [ns - 1, nt - 1])
    top = np.full((ns, nt), -np.inf)
    np.maximum.at(top, (cells[:, 0], cells[:, 1]), solid[:, 2])
    k = int(np.ceil(free / g)) + 1
    ii, jj = np.mgrid[-k : k + 1, -k : k + 1]
    disc = (ii**2 + jj**2) * g * g <= (free + g) ** 2
    top = maximum_filter(top, footprint=disc, mode="constant", cval=-np.inf)
    fits = zs[None, None, :] > top[:, :, None]
    i_s, i_t, i_z = np.nonzero(fits)
    if len(i_s) == 0:
        return None
    cand = np.stack([lo[0] + i_s * g, lo[1] + i_t * g, zs[i_z]], axis=1)
    # (a) the sphere fits, and some link point is near enough to be a bar ahead of it.
    band = 0.7 * r
    ahead_len = free + config.hook_reach
    behind_len = free + config.hook_depth
    reach = float(np.sqrt(ahead_len**2 + 2 * band**2))
    dist, _ = cKDTree(local).query(cand, k=1, distance_upper_bound=reach)
    keep = (dist > free) & np.isfinite(dist)
    if solid is not local:
        blocked, _ = cKDTree(solid).query(cand, k=1, distance_upper_bound=free)
        keep &= ~np.isfinite(blocked)
    cand = cand[keep]
    if len(cand) == 0:
        return None
    # (d) a bar ahead and a face behind.
    ahead = _box_counts(
        local, cand + [ahead_len / 2, 0.0, 0.0], np.array([ahead_len / 2, band, band])
    )
    keep = ahead >= config.hook_min_points
    cand, ahead = cand[keep], ahead[keep]
    if len(cand) == 0:
        return None
    behind = _box_counts(
        local, cand - [behind_len / 2, 0.0, 0.0], np.array([behind_len / 2, band, band])
    )
    keep = behind >= config.hook_min_points
    cand, ahead = cand[keep], ahead[keep]
    if len(cand) == 0:
        return None
    # The places with a good grip on the bar; of them the one nearest their middle.
    strong = np.flatnonzero(ahead >= 0.5 * ahead.max())
    middle = cand[strong, 1:].mean(axis=0)
    best = int(strong[np.argmin(np.linalg.norm(cand[strong, 1:] - middle, axis=1))])
    c = cand[best]
    same = (np.abs(cand[:, 1] - c[1]) < 1e-9) & (np.abs(cand[:, 2] - c[2]) < 1e-9)
    s_run = cand[same, 0]
    # The free run of grid steps along the pull that contains the chosen centre.
    order = np.sort(s_run)
    k = int(np.searchsorted(order, c[0]))
    i0 = k
    while i0 > 0 and order[i0] - order[i0 - 1] < 1.5 * g:
        i0 -= 1
    i1 = k
    while i1 < len(order) - 1 and order[i1 + 1] - order[i1] < 1.5 * g:
        i1 += 1
    s_mid = 0.5 * (order[i0] + order[i1])
    centre = o + s_mid * d + c[1] * side + c[2] * n
    return Hook(centre_W=centre, gap=float(order[i1] - order[i0]), bar_points=int(ahead[best]))


def _direction_for(action: str, axes: LinkAxes) -> np.ndarray:
    kind, along = action.split("_", 1)
    if along == "major":
        d = axes.major_W
    elif along == "minor":
        d = axes.minor_W
    else:
        # Of the two diagonals, the one (with its sign) that points most away from the arm:
        # both axes are signed away from the arm, so their sum is that diagonal.
        d = axes.major_W + axes.minor_W
        d = d / np.linalg.norm(d)
    return d if kind == "push" else -d


def push_primitive(
    points_W,
    action: str,
    *,
    link: int = -1,
    table_normal_W=(0.0, 0.0, 1.0),
    table_point_W=(0.0, 0.0, 0.0),
    arm_position_W=(0.0, 0.0, 0.0),
    obstacles_W=None,
    config: PushPrimitiveConfig | None = None,
) -> PushCommand:
    """One of the six primitives on a link.

    Args:
        points_W: (N, 3) points of the link in the world frame, m (N >= 3).
        action: one of :data:`ACTIONS`.
        link: the perceived body id, stored on the command.
        table_normal_W: the table's normal.
        table_point_W: a point on the table plane, m.
        arm_position_W: the arm base position, m (pushes go away from it, pulls toward it).
        obstacles_W: optional (M, 3) points of everything else seen (the other links): a
            pull's hook must be free of them too (:func:`find_hook`).
        config: the primitive parameters.

    Returns:
        A :class:`PushCommand` with the contact point on the link's boundary at the
        side opposite the direction, at contact height, and a direction in the table plane.

    Raises:
        ValueError: an unknown action, or bad points (see :func:`link_axes_in_plane`).
    """
    if action not in ACTIONS:
        raise ValueError(f"action: expected one of {ACTIONS}, got {action!r}")
    config = config or PushPrimitiveConfig()
    axes = link_axes_in_plane(
        points_W,
        table_normal_W=table_normal_W,
        table_point_W=table_point_W,
        arm_position_W=arm_position_W,
        config=config,
    )
    return _command(
        np.asarray(points_W, dtype=float), action, axes, link, table_point_W, config, obstacles_W
    )


def _command(
    p: np.ndarray,
    action: str,
    axes: LinkAxes,
    link: int,
    table_point_W,
    config: PushPrimitiveConfig,
    obstacles_W=None,
) -> PushCommand:
    d = _direction_for(action, axes)
    if config.hooks and action.startswith("pull"):
        hook = find_hook(
            p,
            d,
            table_normal_W=axes.normal_W,
            table_point_W=table_point_W,
            obstacles_W=obstacles_W,
            config=config,
        )
        if hook is not None:
            # The controller's pre-push point (the fingertip centre) is then the gap's middle.
            contact = hook.centre_W + (config.fingertip_radius + config.pre_push_offset) * d
            return PushCommand(
                contact_point_W=contact,
                direction_W=d,
                distance=config.distance,
                max_force=config.max_force,
                link=link,
                action=action,
            )
    side = np.cross(axes.normal_W, d)
    rel = p[axes.inliers] - axes.centre_W
    s = rel @ d
    t = rel @ side
    band = np.abs(t) <= config.band_half_width
    if np.count_nonzero(band) < config.min_band_points:
        band = np.ones(len(s), dtype=bool)
    s_contact = float(np.quantile(s[band], config.boundary_quantile))
    # The link's bottom and top where the fingertip touches it: the band points within
    # `contact_depth` of the boundary (a tilted screen or a stapler's raised arm is
    # higher at its far end than on average); all of the link if too few are there.
    heights = (rel @ axes.normal_W)[band] + float(
        (axes.centre_W - np.asarray(table_point_W)) @ axes.normal_W
    )
    near = s[band] <= s_contact + config.contact_depth
    bottom, top = axes.bottom, axes.height
    if np.count_nonzero(near) >= config.min_band_points:
        bottom = float(np.quantile(heights[near], 0.02))
        top = float(np.quantile(heights[near], 0.98))
    height = max(
        config.min_contact_height,
        bottom + config.contact_height_fraction * (top - bottom),
    )
    o = np.asarray(table_point_W, dtype=float)
    # The centre lies on the table plane; move along d to the boundary, then up.
    contact = axes.centre_W + s_contact * d
    contact = contact - axes.normal_W * float((contact - o) @ axes.normal_W)
    contact = contact + height * axes.normal_W
    return PushCommand(
        contact_point_W=contact,
        direction_W=d,
        distance=config.distance,
        max_force=config.max_force,
        link=link,
        action=action,
    )


def push_primitives(
    points_W,
    *,
    link: int = -1,
    table_normal_W=(0.0, 0.0, 1.0),
    table_point_W=(0.0, 0.0, 0.0),
    arm_position_W=(0.0, 0.0, 0.0),
    obstacles_W=None,
    config: PushPrimitiveConfig | None = None,
) -> list[PushCommand]:
    """The six primitives on one link, in the order of :data:`ACTIONS`.

    Args and raises: as :func:`push_primitive` (without ``action``).

    Returns:
        Six :class:`PushCommand`s, one per action name.
    """
    config = config or PushPrimitiveConfig()
    axes = link_axes_in_plane(
        points_W,
        table_normal_W=table_normal_W,
        table_point_W=table_point_W,
        arm_position_W=arm_position_W,
        config=config,
    )
    p = np.asarray(points_W, dtype=float)
    return [
        _command(p, action, axes, link, table_point_W, config, obstacles_W) for action in ACTIONS
    ]
