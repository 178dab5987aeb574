"""Visibility: the nearest of boxes, ellipsoids and the road for every pixel.

Each primitive is intersected only over the pixel rectangle its (near-plane clipped) bounding
polytope projects to, nearest first, and skipped when the depth buffer already hides all of it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ingest.synthetic.camera import MAX_DEPTH_M, NEAR_M, Camera, Rays
from ingest.synthetic.ground import GroundGrid
from ingest.synthetic.terrain import intersect_ground
from ingest.synthetic.world import BoxSet, EllipsoidSet

KIND_SKY = 0
KIND_GROUND = 1
KIND_BOX = 2
KIND_CROWN = 3

# The 12 edges of a box whose corners are enumerated by sign bits (x, y, z) = (4, 2, 1).
_CORNER_SIGNS = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)]) * 2.0 - 1.0
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1])


@dataclass(frozen=True, slots=True)
class Hits:
    """Nearest surface per pixel.

    Attributes:
        depth: (H, W) float64 z-depth, inf where the ray meets nothing (sky).
        kind: (H, W) int8 ``KIND_*``.
        index: (H, W) int32 box or crown index (-1 otherwise).
    """

    depth: np.ndarray
    kind: np.ndarray
    index: np.ndarray


def _box_corners(boxes: BoxSet) -> np.ndarray:
    """(N, 8, 3) world corners of turned boxes."""
    local = boxes.half[:, None, :] * _CORNER_SIGNS[None]  # (N, 8, 3)
    c, s = np.cos(boxes.yaw)[:, None], np.sin(boxes.yaw)[:, None]
    x = boxes.centre[:, None, 0] + c * local[..., 0] + s * local[..., 2]
    z = boxes.centre[:, None, 2] - s * local[..., 0] + c * local[..., 2]
    y = boxes.centre[:, None, 1] + local[..., 1]
    return np.stack([x, y, z], -1)


def screen_rects(
    corners: np.ndarray, rays: Rays, camera: Camera
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel rectangles covered by convex polytopes given by their box corners.

    The polytope is clipped at the near plane (its edges crossing z = NEAR contribute their
    crossing points), so objects beside and behind the camera get exact, finite rectangles.

    Args:
        corners: (N, 8, 3) world corners ordered like ``_CORNER_SIGNS``.

    Returns:
        rects (N, 4) int ``[u0, u1, v0, v1]`` inclusive, visible (N,) bool, z_near (N,).
    """
    cam = (corners - rays.origin) @ rays.R_inv.T  # (N, 8, 3) camera frame
    p0, p1 = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]  # (N, 12, 3)
    z0, z1 = p0[..., 2], p1[..., 2]
    crossing = (z0 - NEAR_M) * (z1 - NEAR_M) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(crossing, (NEAR_M - z0) / (z1 - z0), 0.0)
    clipped = p0 + lam[..., None] * (p1 - p0)
    points = np.concatenate([cam, clipped], axis=1)  # (N, 20, 3)
    valid = np.concatenate([cam[..., 2] >= NEAR_M, crossing], axis=1)
    z = np.maximum(points[..., 2], NEAR_M)
    u = camera.fx * points[..., 0] / z + camera.cx
    v = camera.fy * points[..., 1] / z + camera.cy
    big = np.inf
    u0 = np.floor(np.where(valid, u, big).min(1))
    u1 = np.ceil(np.where(valid, u, -big).max(1))
    v0 = np.floor(np.where(valid, v, big).min(1))
    v1 = np.ceil(np.where(valid, v, -big).max(1))
    z_near = np.where(valid, points[..., 2], big).min(1)
    visible = (
        valid.any(1)
        & (u1 >= 0)
        & (u0 <= camera.width - 1)
        & (v1 >= 0)
        & (v0 <= camera.height - 1)
        & (z_near <= MAX_DEPTH_M)
    )
    rect = np.stack(
        [
            np.clip(u0, 0, camera.width - 1),
            np.clip(u1, 0, camera.width - 1),
            np.clip(v0, 0, camera.height - 1),
            np.clip(v1, 0, camera.height - 1),
        ],
        -1,
    )
    rect = np.where(visible[:, None], rect, 0).astype(np.int64)
    return rect, visible, z_near


def _local_dirs(M: np.ndarray, rays: Rays, rect: np.ndarray) -> list[np.ndarray]:
    """Directions ``M @ [x_n, y_n, 1]`` over a pixel rectangle: 3 arrays of (h, w)."""
    u0, u1, v0, v1 = rect
    xs, ys = rays.x_n[u0 : u1 + 1][None, :], rays.y_n[v0 : v1 + 1][:, None]
    return [M[i, 0] * xs + M[i, 1] * ys + M[i, 2] for i in range(3)]


def _slab(local_dirs: list[np.ndarray], origin: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Ray parameter of the entry into a box [-half, half] (inf for a miss)."""
    t_enter = np.full(local_dirs[0].shape, -np.inf)
    t_exit = np.full(local_dirs[0].shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for d, o, h in zip(local_dirs, origin, half, strict=True):
            inv = 1.0 / d
            ta, tb = (-h - o) * inv, (h - o) * inv
            np.maximum(t_enter, np.minimum(ta, tb), out=t_enter)
            np.minimum(t_exit, np.maximum(ta, tb), out=t_exit)
    hit = (t_enter <= t_exit) & (t_enter > NEAR_M)
    return np.where(hit, t_enter, np.inf)


def _ellipsoid(local_dirs: list[np.ndarray], origin: np.ndarray) -> np.ndarray:
    """Ray parameter of the entry into the unit sphere, in scaled coordinates (inf: miss)."""
    dx, dy, dz = local_dirs
    a = dx * dx + dy * dy + dz * dz
    b = origin[0] * dx + origin[1] * dy + origin[2] * dz  # half of the usual B
    c = float(origin @ origin) - 1.0
    disc = b * b - a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / a
    return np.where((disc >= 0) & (t > NEAR_M), t, np.inf)


def _zbuffer_pass(
    hits: Hits,
    order: np.ndarray,
    rects: np.ndarray,
    z_near: np.ndarray,
    kind: int,
    intersect: Callable[[int, np.ndarray], np.ndarray],
) -> None:
    """Intersect primitives nearest first and keep the nearest hit per pixel.

    ``intersect(i, rect)`` returns the (h, w) ray parameter of primitive i over its rectangle.
    """
    for i in order:
        u0, u1, v0, v1 = rects[i]
        depth = hits.depth[v0 : v1 + 1, u0 : u1 + 1]
        if depth.max() < z_near[i]:
            continue  # everything under the rectangle is already nearer
        t = intersect(i, rects[i])
        closer = t < depth
        if closer.any():
            depth[closer] = t[closer]
            hits.kind[v0 : v1 + 1, u0 : u1 + 1][closer] = kind
            hits.index[v0 : v1 + 1, u0 : u1 + 1][closer] = i


def cast(
    rays: Rays, camera: Camera, ground: GroundGrid, boxes: BoxSet, crowns: EllipsoidSet
) -> Hits:
    """Nearest surface of every pixel among ``boxes``, ``crowns`` and the road.

    Objects go first; the road is then only searched in front of them (most rays that graze
    the road's horizon end on a building long before).
    """
    shape = rays.dx.shape
    hits = Hits(
        depth=np.full(shape, np.inf),
        kind=np.full(shape, KIND_SKY, np.int8),
        index=np.full(shape, -1, np.int32),
    )
    o = rays.origin
    if len(boxes):
        rects, visible, z_near = screen_rects(_box_corners(boxes), rays, camera)
        order = np.flatnonzero(visible)[np.argsort(z_near[visible], kind="stable")]
        cos, sin = np.cos(boxes.yaw), np.sin(boxes.yaw)

        def box_hit(i: int, rect: np.ndarray) -> np.ndarray:
            # Local frame: x_l = cos X - sin Z, z_l = sin X + cos Z (inverse of the yaw).
            Ry_inv = np.array([[cos[i], 0.0, -sin[i]], [0.0, 1.0, 0.0], [sin[i], 0.0, cos[i]]])
            local_origin = Ry_inv @ (o - boxes.centre[i])
            return _slab(_local_dirs(Ry_inv @ rays.R, rays, rect), local_origin, boxes.half[i])

        _zbuffer_pass(hits, order, rects, z_near, KIND_BOX, box_hit)
    if len(crowns):
        corners = crowns.centre[:, None, :] + crowns.radii[:, None, :] * _CORNER_SIGNS[None]
        rects, visible, z_near = screen_rects(corners, rays, camera)
        order = np.flatnonzero(visible)[np.argsort(z_near[visible], kind="stable")]

        def crown_hit(i: int, rect: np.ndarray) -> np.ndarray:
            scale = 1.0 / crowns.radii[i]
            local_origin = (o - crowns.centre[i]) * scale
            return _ellipsoid(_local_dirs(scale[:, None] * rays.R, rays, rect), local_origin)

        _zbuffer_pass(hits, order, rects, z_near, KIND_CROWN, crown_hit)
    road = intersect_ground(rays, ground, hits.depth)
    nearer = road < hits.depth
    hits.depth[nearer] = road[nearer]
    hits.kind[nearer] = KIND_GROUND
    hits.index[nearer] = -1
    return hits
