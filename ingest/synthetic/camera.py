"""Pinhole camera of the synthetic world, in the conventions of ``models/geometry.py``.

Pixel ``(u, v)`` is the centre of column u, row v (u = 0..W-1), so a camera point
``(X, Y, Z)`` projects to ``u = fx * X / Z + cx``, ``v = fy * Y / Z + cy``.

Rays are parametrised as ``p = o + t * R @ [x_n, y_n, 1]`` with ``[x_n, y_n, 1] = K^-1 [u, v, 1]``:
the camera-frame direction has z = 1, so the ray parameter ``t`` of a hit *is* its z-depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# KITTI odometry image_2: fx = 718.856 at width 1241 (and 1242 in the raw data), i.e. a
# horizontal field of view of about 82 degrees. Every size keeps that field of view.
KITTI_FOCAL_PER_WIDTH = 718.856 / 1241.0

NEAR_M = 0.05  # nearest visible surface
# Rendered surfaces end here (farther is sky). Below 65535 / 256 m, so KITTI's 16-bit depth
# PNGs represent every rendered depth.
MAX_DEPTH_M = 250.0


@dataclass(frozen=True, slots=True)
class Camera:
    """Intrinsics of one image size: focal lengths and principal point in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, factor: int) -> Camera:
        """Return the camera of the same view rendered ``factor`` times larger per axis.

        Sub-pixel centres of the large image land symmetrically around each pixel centre of
        this one: ``u_large = (u + 0.5) * factor - 0.5`` (the rule of ``scale_intrinsics``).
        """
        return Camera(
            width=self.width * factor,
            height=self.height * factor,
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
        )


@dataclass(frozen=True, slots=True)
class Rays:
    """Per-pixel world ray directions of one camera pose.

    Attributes:
        origin: (3,) camera centre in the world.
        R: (3, 3) camera-to-world rotation; R_inv its exact inverse.
        x_n: (W,) and y_n: (H,) normalised image coordinates ``(u - cx) / fx``.
        dx, dy, dz: (H, W) float64 world direction components (camera z component 1).
    """

    origin: np.ndarray
    R: np.ndarray
    R_inv: np.ndarray
    x_n: np.ndarray
    y_n: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dz: np.ndarray


def camera_rays(camera: Camera, T_world_cam: np.ndarray) -> Rays:
    """Rays through every pixel centre of ``camera`` at pose ``T_world_cam`` (4, 4)."""
    x_n = (np.arange(camera.width) - camera.cx) / camera.fx
    y_n = (np.arange(camera.height) - camera.cy) / camera.fy
    R = np.asarray(T_world_cam[:3, :3], np.float64)
    # d = R @ [x_n, y_n, 1]; x_n varies along columns only, y_n along rows only.
    dirs = [R[i, 0] * x_n[None, :] + R[i, 1] * y_n[:, None] + R[i, 2] for i in range(3)]
    return Rays(
        origin=np.asarray(T_world_cam[:3, 3], np.float64),
        R=R,
        R_inv=np.linalg.inv(R),
        x_n=x_n,
        y_n=y_n,
        dx=dirs[0],
        dy=dirs[1],
        dz=dirs[2],
    )


def camera_for_size(width: int, height: int, *, focal_px: float | None = None) -> Camera:
    """Return square-pixel intrinsics with the principal point at the image centre.

    Args:
        width: image width W in pixels.
        height: image height H in pixels.
        focal_px: focal length in pixels; default keeps KITTI's horizontal field of view.

    Returns:
        Camera with ``cx = (W - 1) / 2`` and ``cy = (H - 1) / 2`` (pixel-centre convention).
    """
    if width < 2 or height < 2:
        raise ValueError(f"image size must be at least 2x2 pixels, got {width}x{height}")
    focal = KITTI_FOCAL_PER_WIDTH * width if focal_px is None else float(focal_px)
    if focal <= 0:
        raise ValueError(f"focal length must be positive, got {focal}")
    return Camera(
        width=width, height=height, fx=focal, fy=focal, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0
    )
