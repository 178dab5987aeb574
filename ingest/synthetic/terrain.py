"""Ray casting of the road: the first hit of each ray on the height field ``y = h(x, z)``.

The road is smooth, and bounds on its height and slope (per block of the ground grid) tell
where a ray can meet it at all. Most rays are settled by a few Newton steps from the road's
tangent plane under the camera; rays that cross the road at most once are bracketed by their
window; the few that may cross it several times (grazing the horizon) are narrowed down with
block height bounds and marched. Every accepted hit is within ``GROUND_TOLERANCE_M`` of the
road surface.
"""

from __future__ import annotations

import numpy as np

from ingest.synthetic.camera import MAX_DEPTH_M, NEAR_M, Rays
from ingest.synthetic.ground import HEIGHT_BLOCK, GroundGrid

NEWTON_STEPS = 6
GROUND_TOLERANCE_M = 1e-4  # height residual of an accepted road hit, metres
MIN_SLOPE_GAIN = 1e-6  # Newton needs rays that descend relative to the road
BOUND_MARGIN_M = 0.01  # margin on the float32 block bounds of the road height
MARCH_SAMPLES = 16  # fine samples where the road is within reach
SLOPE_MARGIN = 1.05  # safety factor on the height field's slope bound
ILLINOIS_STEPS = 12


def _ground_gap(
    ground: GroundGrid, o: np.ndarray, t: np.ndarray, d: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """How far the ray point is below the road (y down: > 0 is under it), and d/dt of that."""
    h, hx, hz = ground.bilinear(ground.height, o[0] + t * d[0], o[2] + t * d[2])
    return o[1] + t * d[1] - h, d[1] - hx * d[0] - hz * d[2]


def _newton(
    ground: GroundGrid, o: np.ndarray, t: np.ndarray, d: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Newton iterations on the shrinking set of unconverged rays.

    Returns:
        t (N,) and converged (N,) bool.
    """
    converged = np.zeros(t.shape, bool)
    active = np.arange(t.size)
    for _ in range(NEWTON_STEPS):
        gap, slope = _ground_gap(ground, o, t[active], [c[active] for c in d])
        done = np.abs(gap) < GROUND_TOLERANCE_M
        converged[active[done]] = True
        keep = ~done & (slope > MIN_SLOPE_GAIN)
        active, gap, slope = active[keep], gap[keep], slope[keep]
        t[active] -= gap / slope
        inside = (t[active] > 0.0) & (t[active] < 2.0 * MAX_DEPTH_M)
        active = active[inside]
        if not active.size:
            break
    return t, converged


def _illinois(
    ground: GroundGrid,
    o: np.ndarray,
    d: list[np.ndarray],
    t_lo: np.ndarray,
    t_hi: np.ndarray,
    f_lo: np.ndarray,
    f_hi: np.ndarray,
) -> np.ndarray:
    """Refine brackets ``f(t_lo) <= 0 < f(t_hi)`` with the Illinois variant of regula falsi."""
    t = t_hi.copy()
    side = np.zeros(t.size, np.int8)
    for _ in range(ILLINOIS_STEPS):
        t = t_hi - f_hi * (t_hi - t_lo) / (f_hi - f_lo)
        f = _ground_gap(ground, o, t, d)[0]
        under = f > 0
        # Illinois: halve the stale end's value when the same end is kept twice in a row.
        f_lo = np.where(under & (side == 1), 0.5 * f_lo, f_lo)
        f_hi = np.where(~under & (side == -1), 0.5 * f_hi, f_hi)
        t_hi, f_hi = np.where(under, t, t_hi), np.where(under, f, f_hi)
        t_lo, f_lo = np.where(under, t_lo, t), np.where(under, f_lo, f)
        side = np.where(under, 1, -1).astype(np.int8)
    return t


def _marched(
    ground: GroundGrid, o: np.ndarray, d: list[np.ndarray], lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """First road hit in ``[lo, hi]``: march to the first sample under the road, then refine.

    Returns:
        t (N,), inf where no sample is under the road.
    """
    n = d[0].size
    steps = np.geomspace(1.0, 2.0, MARCH_SAMPLES) - 1.0  # 0 .. 1, denser near the camera
    grid_t = lo[:, None] + (hi - lo)[:, None] * steps[None, :]
    gap = _ground_gap(ground, o, grid_t.ravel(), [np.repeat(c, MARCH_SAMPLES) for c in d])[
        0
    ].reshape(n, MARCH_SAMPLES)
    below = gap > 0
    first = np.argmax(below, axis=1)
    rows = np.flatnonzero(below.any(1) & (first > 0))
    out = np.full(n, np.inf)
    out[rows] = _illinois(
        ground,
        o,
        [c[rows] for c in d],
        grid_t[rows, first[rows] - 1],
        grid_t[rows, first[rows]],
        gap[rows, first[rows] - 1],
        gap[rows, first[rows]],
    )
    return out


def _coarse_bracket(
    ground: GroundGrid, o: np.ndarray, d: list[np.ndarray], lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Narrow ``[lo, hi]`` to where a ray can touch the road, from block height bounds.

    Samples are at most one block apart horizontally, so each segment between samples lies
    within the 3 x 3 blocks around its first sample, whose highest and lowest road
    (``near_top``, ``near_bottom``) bound the road under the whole segment. Segments wholly
    above the highest road are clear; past a segment wholly under the lowest road the ray is
    under the road. Rays are grouped by how many samples their interval needs.

    Returns:
        start (N,), inf for rays that are clear all along, and end (N,).
    """
    span = HEIGHT_BLOCK * ground.res
    reach = (hi - lo) * np.sqrt(d[0] ** 2 + d[2] ** 2)  # horizontal length of the interval
    needed = np.ceil(reach / span).astype(np.int64) + 1
    start, end = np.full(lo.size, np.inf), hi.copy()
    samples = 2
    while True:
        rows = np.flatnonzero(
            (needed <= samples) & (needed > samples // 2) if samples > 2 else needed <= samples
        )
        if rows.size:
            start[rows], end[rows] = _coarse_samples(
                ground, o, [c[rows] for c in d], lo[rows], hi[rows], samples
            )
        if samples >= needed.max(initial=0):
            return start, end
        samples *= 2


def _coarse_samples(
    ground: GroundGrid, o: np.ndarray, d: list[np.ndarray], lo: np.ndarray, hi: np.ndarray, num: int
) -> tuple[np.ndarray, np.ndarray]:
    """``_coarse_bracket`` for rays that need ``num`` samples (float32, 1 cm bound margin)."""
    frac = np.linspace(0.0, 1.0, num, dtype=np.float32)
    lo32, hi32 = lo.astype(np.float32), hi.astype(np.float32)
    t = lo32[:, None] + (hi32 - lo32)[:, None] * frac[None, :]  # (N, S)
    dx, dy, dz = (c.astype(np.float32)[:, None] for c in d)
    top, bottom = ground.block_bounds(np.float32(o[0]) + t * dx, np.float32(o[2]) + t * dz)
    y = np.float32(o[1]) + t * dy
    y_low = np.maximum(y[:, :-1], y[:, 1:])  # y down: the lowest point of each segment
    y_high = np.minimum(y[:, :-1], y[:, 1:])
    may_touch = y_low >= top[:, :-1] - BOUND_MARGIN_M
    under = y_high > bottom[:, :-1] + BOUND_MARGIN_M
    first = np.argmax(may_touch, axis=1)
    rows = np.arange(lo.size)
    start = np.where(may_touch.any(1), t[rows, first], np.inf).astype(np.float64)
    last = np.where(under.any(1), np.argmax(under, axis=1) + 1, num - 1)
    return np.maximum(start, lo), np.minimum(t[rows, last].astype(np.float64), hi)


def _ground_window(
    rays: Rays, ground: GroundGrid, height_above: float, limit: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rays that can meet the road before ``limit``, and the t-interval where they can.

    With slope bound G the road at horizontal distance r is within ``G r`` of the height
    under the camera, so a ray meets it only after ``t = h / (d_y + G |d_xz|)`` and is surely
    under it after ``t = h / (d_y - G |d_xz|)`` (h: camera height above the road). The local
    band of road heights bounds the interval further.

    Returns:
        candidates (N,) flat pixel indices, lo (N,), hi (N,) and monotone (N,) bool: the
        ray's height above the road only decreases, so it meets the road at most once.
    """
    o = rays.origin
    dx, dy, dz = rays.dx.ravel(), rays.dy.ravel(), rays.dz.ravel()
    # y down: y_top is the highest road within reach; bounds hold within MAX_DEPTH_M.
    y_top, y_bottom, max_slope = ground.height_range(o[0], o[2], MAX_DEPTH_M)
    slope = SLOPE_MARGIN * max_slope * np.sqrt(dx * dx + dz * dz)
    rise, fall = dy + slope, dy - slope
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.where(rise > 0, height_above / rise, np.inf)
        hi = np.where(fall > 0, height_above / fall, np.inf)
        # Descending rays reach the highest road only after y_top and are under the lowest
        # after y_bottom; ascending rays are above every road once above y_top.
        lo = np.maximum(lo, np.where(dy > 0, (y_top - o[1]) / dy, 0.0))
        hi = np.minimum(
            hi,
            np.where(dy > 0, (y_bottom - o[1]) / dy, np.where(dy < 0, (y_top - o[1]) / dy, np.inf)),
        )
    hi = np.minimum(hi, np.minimum(limit.ravel(), MAX_DEPTH_M))
    candidates = np.flatnonzero(lo <= hi)
    return (candidates, np.maximum(lo[candidates], NEAR_M), hi[candidates], fall[candidates] > 0)


def intersect_ground(rays: Rays, ground: GroundGrid, limit: np.ndarray | None = None) -> np.ndarray:
    """(H, W) z-depth of the first road hit nearer than ``limit`` (H, W), inf for none.

    Rays whose height above the road only decreases cross it at most once, and not at all if
    they are still above it at the end of their window (often the object they hit). Newton
    from the road's tangent plane under the camera settles almost every other ray in two or
    three steps; the rest are bracketed and refined robustly.
    """
    o = rays.origin
    h0, gx0, gz0 = ground.bilinear(ground.height, o[:1], o[2:])
    height_above = float(h0[0] - o[1])
    depth = np.full(rays.dx.size, np.inf)
    if height_above <= 0:
        return depth.reshape(rays.dx.shape)  # under the road: nothing to see of it
    if limit is None:
        limit = np.full(rays.dx.shape, np.inf)
    candidates, lo, hi, monotone = _ground_window(rays, ground, height_above, limit)
    d = [rays.dx.ravel()[candidates], rays.dy.ravel()[candidates], rays.dz.ravel()[candidates]]
    f_hi = np.full(candidates.size, np.inf)
    once = np.flatnonzero(monotone)
    f_hi[once] = _ground_gap(ground, o, hi[once], [c[once] for c in d])[0]
    reach = np.flatnonzero(f_hi > 0)  # monotone rays under the road at hi, and all others
    candidates, lo, hi, monotone, f_hi = (a[reach] for a in (candidates, lo, hi, monotone, f_hi))
    d = [c[reach] for c in d]
    gain = d[1] - gx0 * d[0] - gz0 * d[2]  # descent rate of the ray over the tangent plane
    with np.errstate(divide="ignore"):
        t0 = np.where(gain > MIN_SLOPE_GAIN, height_above / gain, hi)
    t, converged = _newton(ground, o, np.clip(t0, lo, hi), d)
    # A root past hi is hidden (behind an object) or beyond reach; before lo it is not first.
    converged &= (t >= lo - GROUND_TOLERANCE_M) & (t <= hi)
    t = np.where(converged, t, np.inf)
    once = np.flatnonzero(~converged & monotone)
    if once.size:  # the single crossing is bracketed by [lo, hi]
        dirs = [c[once] for c in d]
        f_lo = _ground_gap(ground, o, lo[once], dirs)[0]
        t[once] = _illinois(ground, o, dirs, lo[once], hi[once], np.minimum(f_lo, 0.0), f_hi[once])
    several = np.flatnonzero(~converged & ~monotone)
    if several.size:
        dirs = [c[several] for c in d]
        start, end = _coarse_bracket(ground, o, dirs, lo[several], hi[several])
        near = np.flatnonzero(np.isfinite(start) & (start < end))
        if near.size:
            t[several[near]] = _marched(ground, o, [c[near] for c in dirs], start[near], end[near])
    ok = np.isfinite(t) & (t > NEAR_M) & (t <= hi)
    depth[candidates[ok]] = t[ok]
    return depth.reshape(rays.dx.shape)
