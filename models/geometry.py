"""Camera geometry: the one place where every convention of the project is defined.

Legend
------
- Letters: B = batch, N = context (source) frames, H, W = image size, P = H*W pixels.
- Transforms: ``T_a_b`` is a ``(B, 4, 4)`` rigid transform that maps homogeneous points
  expressed in frame b into frame a: ``p_a = T_a_b @ p_b``. Adjacent indices cancel,
  ``T_a_c = T_a_b @ T_b_c`` (``compose_transforms``), and ``T_b_a = invert_transform(T_a_b)``.
  A camera pose in a world frame (KITTI ``poses/NN.txt``) is ``T_world_cam``.
- Pose vector: ``(B, 6)`` laid out ``[tx, ty, tz, rx, ry, rz]``, translation first, Euler
  angles in radians, rotation ``R = Rx(rx) @ Ry(ry) @ Rz(rz)`` (SfMLearner / packnet order;
  paper section 3.2 says "Euler parameterization"). ``pose_vec_to_transform`` gives
  ``T = [R | t]``, i.e. ``p_a = R p_b + t``.
- Camera frame: x right, y down, z forward (optical axis). Depth is metric z-depth along the
  optical axis, never ray length.
- Pixels: pixel ``(u, v)`` is the *centre* of column u, row v, with u = 0..W-1, v = 0..H-1.
  Normalisation to ``[-1, 1]`` for ``grid_sample`` uses ``2u/(W-1) - 1``, which is exact only
  with ``align_corners=True``; both happen inside ``warp_image`` and nowhere else.
- Intrinsics: ``K`` is ``(B, 3, 3)`` for the image it is used with. Resizing an image with a
  pixel-area resampler (``F.interpolate(align_corners=False)``, ``cv2.resize``) maps pixel
  centres ``u -> (u + 0.5) * s - 0.5``, so ``scale_intrinsics`` moves the principal point the
  same way; cropping subtracts the crop offset; a horizontal flip maps ``cx -> W - 1 - cx``.

Every function here is pure: no state, no config, no device choice (inputs decide dtype and
device), any batch size.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# The warp divides by the projected z. Points at or behind the camera have no valid
# projection; clamping keeps the division finite (Pinard / SC-SfMLearner use the same 1e-3).
MIN_PROJECTED_DEPTH = 1e-3

# Sampling convention used by warp_image, spelled out once (see module docstring).
ALIGN_CORNERS = True


def pixel_grid(
    height: int,
    width: int,
    *,
    device: torch.device | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Return homogeneous pixel-centre coordinates ``[u, v, 1]``.

    Returns:
        (3, P) with P = height * width, row-major (v outer, u inner).
    """
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )  # each (H, W)
    ones = torch.ones_like(u)
    return torch.stack([u, v, ones]).reshape(3, -1)  # (3, P)


def backproject(depth: torch.Tensor, K_inv: torch.Tensor) -> torch.Tensor:
    """Lift every pixel to a 3D point in its camera frame.

    Args:
        depth: (B, 1, H, W) z-depth.
        K_inv: (B, 3, 3) inverse intrinsics.

    Returns:
        (B, 3, P) points ``X = depth * K^-1 [u v 1]^T``.
    """
    B, _, H, W = depth.shape
    grid = pixel_grid(H, W, device=depth.device, dtype=depth.dtype)  # (3, P)
    rays = K_inv @ grid  # (B, 3, P), z-component of each ray is 1 for a pinhole K
    return rays * depth.reshape(B, 1, H * W)


def transform_points(T_a_b: torch.Tensor, points_b: torch.Tensor) -> torch.Tensor:
    """Map points from frame b into frame a.

    Args:
        T_a_b: (B, 4, 4).
        points_b: (B, 3, P).

    Returns:
        (B, 3, P) points in frame a.
    """
    R = T_a_b[:, :3, :3]  # (B, 3, 3)
    t = T_a_b[:, :3, 3:]  # (B, 3, 1)
    return R @ points_b + t


def project(points: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Project camera-frame points to pixel coordinates.

    Args:
        points: (B, 3, P) camera-frame points.
        K: (B, 3, 3) intrinsics.

    Returns:
        pixels: (B, 2, P) pixel coordinates ``(u, v)``.
        z: (B, 1, P) z-depth of each point before clamping (<= 0 means behind the camera).
    """
    z = points[:, 2:3]  # (B, 1, P)
    normalised = points / z.clamp(min=MIN_PROJECTED_DEPTH)  # (B, 3, P), rows x/z, y/z, ~1
    normalised = torch.cat([normalised[:, :2], torch.ones_like(z)], dim=1)
    pixels = (K @ normalised)[:, :2]  # (B, 2, P)
    return pixels, z


def pixels_to_sampling_grid(pixels: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Convert pixel coordinates to the ``[-1, 1]`` grid ``grid_sample`` expects.

    Matches ``align_corners=True``: u = 0 maps to -1 and u = W - 1 maps to +1.

    Args:
        pixels: (B, 2, P) pixel coordinates, P = height * width.

    Returns:
        (B, H, W, 2) normalised ``(x, y)`` sampling grid.
    """
    B = pixels.shape[0]
    u = 2.0 * pixels[:, 0] / (width - 1) - 1.0  # (B, P)
    v = 2.0 * pixels[:, 1] / (height - 1) - 1.0
    return torch.stack([u, v], dim=-1).reshape(B, height, width, 2)


# How far past the outermost pixel centres a projection still counts as inside the image.
# The back-projection and projection of an identity warp round the edge pixels to a few 1e-5
# px beyond the border (float32, 128 px), which an exact test would call outside.
INSIDE_TOLERANCE_PX = 1e-3


def projects_inside(pixels: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(B, P) bool: True where ``pixels`` (B, 2, P) fall within the image's pixel centres,
    0..W-1 by 0..H-1 (``align_corners=True``), up to ``INSIDE_TOLERANCE_PX``; False where NaN.
    """
    u, v = pixels[:, 0], pixels[:, 1]
    low, tol = -INSIDE_TOLERANCE_PX, INSIDE_TOLERANCE_PX
    return (u >= low) & (u <= width - 1 + tol) & (v >= low) & (v <= height - 1 + tol)


# Where a NaN sampling position is sampled instead (``warp_image``): beyond every edge.
OUTSIDE_GRID = 2.0


def warp_image(
    source: torch.Tensor,
    depth_tgt: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    *,
    padding_mode: str = "border",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse-warp a source image into the target view.

    For every target pixel, back-project it with the target depth, move the point into the
    source camera with ``T_src_tgt`` and sample the source image there (bilinear).

    Args:
        source: (B, C, H, W) source image.
        depth_tgt: (B, 1, H, W) z-depth of the target view.
        T_src_tgt: (B, 4, 4) maps target-camera points into the source camera.
        K: (B, 3, 3) intrinsics shared by both views at this resolution.
        padding_mode: ``grid_sample`` padding for points that leave the source image.

    Returns:
        warped: (B, C, H, W) the source resampled in the target view.
        valid: (B, 1, H, W) bool, True where the point lies in front of the source camera and
            projects inside the source image.
    """
    B, _, H, W = source.shape
    # Geometry stays in at least float32 even under autocast: the division by z and the
    # sub-pixel sampling positions lose whole pixels in float16.
    geo_dtype = torch.promote_types(depth_tgt.dtype, torch.float32)
    depth = depth_tgt.to(geo_dtype)
    K = K.to(geo_dtype)
    points_tgt = backproject(depth, torch.linalg.inv(K))  # (B, 3, P)
    points_src = transform_points(T_src_tgt.to(geo_dtype), points_tgt)  # (B, 3, P)
    pixels, z = project(points_src, K)  # (B, 2, P), (B, 1, P)
    grid = pixels_to_sampling_grid(pixels, H, W)  # (B, H, W, 2)
    # A NaN sampling position (a diverged pose or depth) crashes grid_sample's CPU backward
    # with a segmentation fault (torch 2.13), which kills the worker instead of raising. It
    # is sampled from outside the image instead, and its warped value is NaN, so the loss
    # turns NaN and the collapse check stops the run with a message.
    lost = grid.isnan().any(dim=-1, keepdim=True)  # (B, H, W, 1)
    warped = F.grid_sample(
        source,
        torch.where(lost, OUTSIDE_GRID, grid).to(source.dtype),
        mode="bilinear",
        padding_mode=padding_mode,
        align_corners=ALIGN_CORNERS,
    )
    warped = torch.where(lost.permute(0, 3, 1, 2), torch.nan, warped)
    inside = projects_inside(pixels, H, W).reshape(B, H, W)  # False where NaN
    in_front = z.reshape(B, H, W) > MIN_PROJECTED_DEPTH
    return warped, (inside & in_front).unsqueeze(1)


def _axis_rotation(angle: torch.Tensor, axis: int) -> torch.Tensor:
    """Rotation by ``angle`` (B,) about one coordinate axis, returned as (B, 3, 3)."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == 0:
        rows = [one, zero, zero, zero, c, -s, zero, s, c]
    elif axis == 1:
        rows = [c, zero, s, zero, one, zero, -s, zero, c]
    else:
        rows = [c, -s, zero, s, c, zero, zero, zero, one]
    return torch.stack(rows, dim=-1).reshape(-1, 3, 3)


def euler_to_rotation(angles: torch.Tensor) -> torch.Tensor:
    """Convert Euler angles to a rotation matrix, ``R = Rx(rx) @ Ry(ry) @ Rz(rz)``.

    Args:
        angles: (B, 3) ``[rx, ry, rz]`` in radians.

    Returns:
        (B, 3, 3) rotation matrices.
    """
    Rx = _axis_rotation(angles[:, 0], 0)
    Ry = _axis_rotation(angles[:, 1], 1)
    Rz = _axis_rotation(angles[:, 2], 2)
    return Rx @ Ry @ Rz


def rotation_to_euler(R: torch.Tensor) -> torch.Tensor:
    """Invert ``euler_to_rotation`` for ``ry`` in ``(-pi/2, pi/2)``.

    From ``R = Rx Ry Rz``: ``R[0,2] = sin(ry)``, ``R[1,2] = -sin(rx) cos(ry)``,
    ``R[2,2] = cos(rx) cos(ry)``, ``R[0,1] = -cos(ry) sin(rz)``, ``R[0,0] = cos(ry) cos(rz)``.

    Args:
        R: (B, 3, 3) rotation matrices.

    Returns:
        (B, 3) ``[rx, ry, rz]`` in radians.
    """
    ry = torch.asin(R[:, 0, 2].clamp(-1.0, 1.0))
    rx = torch.atan2(-R[:, 1, 2], R[:, 2, 2])
    rz = torch.atan2(-R[:, 0, 1], R[:, 0, 0])
    return torch.stack([rx, ry, rz], dim=-1)


def make_transform(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Assemble ``[R | t]`` into homogeneous form.

    Args:
        R: (B, 3, 3) rotation.
        t: (B, 3) translation.

    Returns:
        (B, 4, 4) rigid transform.
    """
    B = R.shape[0]
    bottom = torch.zeros(B, 1, 4, dtype=R.dtype, device=R.device)
    bottom[:, 0, 3] = 1.0
    top = torch.cat([R, t.unsqueeze(-1)], dim=-1)  # (B, 3, 4)
    return torch.cat([top, bottom], dim=1)  # (B, 4, 4)


def pose_vec_to_transform(pose_vec: torch.Tensor) -> torch.Tensor:
    """Convert ``[tx, ty, tz, rx, ry, rz]`` to a (B, 4, 4) transform ``[R | t]``.

    Args:
        pose_vec: (B, 6) translation then Euler angles (radians).

    Returns:
        (B, 4, 4) transform with ``R = euler_to_rotation(pose_vec[:, 3:])``.
    """
    return make_transform(euler_to_rotation(pose_vec[:, 3:]), pose_vec[:, :3])


def transform_to_pose_vec(T: torch.Tensor) -> torch.Tensor:
    """Invert ``pose_vec_to_transform``.

    Args:
        T: (B, 4, 4) rigid transforms.

    Returns:
        (B, 6) ``[tx, ty, tz, rx, ry, rz]``.
    """
    return torch.cat([T[:, :3, 3], rotation_to_euler(T[:, :3, :3])], dim=-1)


def invert_transform(T_a_b: torch.Tensor) -> torch.Tensor:
    """Return ``T_b_a`` for a rigid ``T_a_b`` using ``R^T`` and ``-R^T t``.

    Args:
        T_a_b: (..., 4, 4) rigid transforms.

    Returns:
        (..., 4, 4) inverse transforms.
    """
    R_t = T_a_b[..., :3, :3].transpose(-1, -2)  # (..., 3, 3)
    t = T_a_b[..., :3, 3:]  # (..., 3, 1)
    top = torch.cat([R_t, -R_t @ t], dim=-1)  # (..., 3, 4)
    return torch.cat([top, T_a_b[..., 3:, :]], dim=-2)


def compose_transforms(T_a_b: torch.Tensor, T_b_c: torch.Tensor) -> torch.Tensor:
    """Return ``T_a_c = T_a_b @ T_b_c`` (adjacent frame indices cancel)."""
    return T_a_b @ T_b_c


def scale_intrinsics(K: torch.Tensor, scale_x: float, scale_y: float) -> torch.Tensor:
    """Intrinsics after resizing the image by ``(scale_x, scale_y)``.

    Pixel-area resampling maps pixel centres ``u -> (u + 0.5) * s - 0.5``, so
    ``f' = f * s`` and ``c' = (c + 0.5) * s - 0.5`` (packnet's half-pixel-correct rule).

    Args:
        K: (..., 3, 3) intrinsics of the original image.
        scale_x: new_width / old_width.
        scale_y: new_height / old_height.

    Returns:
        (..., 3, 3) intrinsics of the resized image.
    """
    K = K.clone()
    K[..., 0, 0] = K[..., 0, 0] * scale_x
    K[..., 0, 1] = K[..., 0, 1] * scale_x
    K[..., 0, 2] = (K[..., 0, 2] + 0.5) * scale_x - 0.5
    K[..., 1, 1] = K[..., 1, 1] * scale_y
    K[..., 1, 2] = (K[..., 1, 2] + 0.5) * scale_y - 0.5
    return K


def crop_intrinsics(K: torch.Tensor, left: float, top: float) -> torch.Tensor:
    """Intrinsics after cropping the image at column ``left``, row ``top``.

    Args:
        K: (..., 3, 3) intrinsics of the uncropped image.

    Returns:
        (..., 3, 3) intrinsics of the crop.
    """
    K = K.clone()
    K[..., 0, 2] = K[..., 0, 2] - left
    K[..., 1, 2] = K[..., 1, 2] - top
    return K


def flip_intrinsics(K: torch.Tensor, width: int) -> torch.Tensor:
    """Intrinsics of the horizontally mirrored image: pixel u goes to ``W - 1 - u``.

    The mirrored image is the view of a mirrored world through a camera with
    ``cx' = W - 1 - cx`` (and the same focal lengths); for self-supervision that is all the
    warp needs.

    Args:
        K: (..., 3, 3) intrinsics.
        width: image width W in pixels.

    Returns:
        (..., 3, 3) intrinsics of the flipped image.
    """
    K = K.clone()
    K[..., 0, 2] = (width - 1) - K[..., 0, 2]
    return K


# Signs of ``[tx, ty, tz, rx, ry, rz]`` under the left-right mirror ``M = diag(-1, 1, 1)``.
MIRROR_POSE_SIGNS = (-1.0, 1.0, 1.0, 1.0, -1.0, -1.0)


def mirror_pose_vec(pose_vec: torch.Tensor) -> torch.Tensor:
    """The motion ``M T M`` that a left-right mirrored camera sees, ``M = diag(-1, 1, 1)``.

    Conjugating by M keeps a rotation about x and reverses those about y and z, whatever the
    Euler order, so ``pose_vec_to_transform(mirror_pose_vec(v))`` equals
    ``M @ pose_vec_to_transform(v) @ M`` exactly; the map is its own inverse.

    Args:
        pose_vec: (B, 6) ``[tx, ty, tz, rx, ry, rz]``.

    Returns:
        (B, 6) the mirrored motion: tx, ry and rz negated.
    """
    return pose_vec * pose_vec.new_tensor(MIRROR_POSE_SIGNS)


def resize_with_intrinsics(
    image: torch.Tensor, K: torch.Tensor, size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Resize images and scale their intrinsics together, so the two can never disagree.

    Args:
        image: (B, C, H, W) images.
        K: (B, 3, 3) intrinsics of ``image``.
        size: ``(height, width)`` of the output.

    Returns:
        resized: (B, C, height, width), bilinear, ``align_corners=False``, antialiased when
            shrinking (pixel-area convention, matching ``scale_intrinsics``).
        K_resized: (B, 3, 3).
    """
    H, W = image.shape[-2:]
    height, width = size
    resized = F.interpolate(
        image, size=size, mode="bilinear", align_corners=False, antialias=height < H or width < W
    )
    return resized, scale_intrinsics(K, width / W, height / H)
