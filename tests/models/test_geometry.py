"""Geometry: shapes, round trips, conventions pinned against hand-derived and cv2 oracles."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from helpers import make_K, smooth_texture, to_tensor

from models.geometry import (
    backproject,
    compose_transforms,
    crop_intrinsics,
    euler_to_rotation,
    flip_intrinsics,
    invert_transform,
    make_transform,
    mirror_pose_vec,
    pixel_grid,
    pixels_to_sampling_grid,
    pose_vec_to_transform,
    project,
    projects_inside,
    resize_with_intrinsics,
    rotation_to_euler,
    transform_points,
    transform_to_pose_vec,
    warp_image,
)
from models.losses import photometric_error


def random_pose_vec(
    batch: int, dtype: torch.dtype = torch.float32, scale: float = 0.3
) -> torch.Tensor:
    return (torch.rand(batch, 6, dtype=dtype) * 2 - 1) * scale


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_backproject_project_round_trip(batch: int, dtype: torch.dtype) -> None:
    H, W = 7, 11
    K = make_K(H, W, batch, dtype)
    depth = torch.rand(batch, 1, H, W, dtype=dtype) * 10 + 0.5
    points = backproject(depth, torch.linalg.inv(K))
    assert points.shape == (batch, 3, H * W)
    torch.testing.assert_close(points[:, 2:], depth.reshape(batch, 1, -1))  # z-depth, not range
    pixels, z = project(points, K)
    assert pixels.shape == (batch, 2, H * W)
    grid = pixel_grid(H, W, dtype=dtype)[:2].expand(batch, 2, -1)
    torch.testing.assert_close(pixels, grid, atol=1e-4, rtol=0)
    torch.testing.assert_close(z, depth.reshape(batch, 1, -1))


@pytest.mark.parametrize("batch", [1, 3])
def test_identity_pose_reproduces_image_exactly(batch: int) -> None:
    # Any depth: with T = I every pixel samples itself. This is the test that catches a
    # (W - 1) normalisation paired with grid_sample's default align_corners=False.
    H, W = 13, 17
    image = torch.rand(batch, 3, H, W)
    depth = torch.rand(batch, 1, H, W) * 50 + 0.1
    T = torch.eye(4).expand(batch, 4, 4)
    warped, valid = warp_image(image, depth, T, make_K(H, W, batch))
    torch.testing.assert_close(warped, image, atol=1e-5, rtol=0)
    assert valid.all()


@pytest.mark.parametrize(("H", "W"), [(128, 128), (64, 64), (96, 320)])
def test_identity_warp_keeps_every_pixel_valid_at_network_sizes(H: int, W: int) -> None:
    # At 128x128 and 64x64 the round trip through inv(K) and K puts edge pixels a few 1e-5 px
    # past the border; an exact inside test marked 140 of 16384 pixels invalid.
    K = torch.tensor([[0.58 * W, 0.0, (W - 1) / 2], [0.0, 1.92 * H, (H - 1) / 2], [0.0, 0.0, 1.0]])
    depth = torch.rand(1, 1, H, W, generator=torch.Generator().manual_seed(0)) * 50 + 1
    _, valid = warp_image(torch.rand(1, 3, H, W), depth, torch.eye(4)[None], K[None])
    assert valid.all()


def test_a_projection_a_pixel_past_the_border_is_outside() -> None:
    H, W = 8, 10
    pixels = torch.tensor([[[0.0, 9.0, 9.5, -0.5, 4.0, float("nan")],
                            [0.0, 7.0, 3.0, 3.0, 7.5, 1.0]]])  # fmt: skip
    inside = projects_inside(pixels, H, W)
    assert inside.tolist() == [[True, True, False, False, False, False]]


def test_identity_check_would_catch_align_corners_mismatch() -> None:
    # The same grid sampled with the other align_corners convention is off by up to half a
    # pixel: the identity test above is sensitive to exactly this bug.
    H, W = 13, 17
    image = torch.rand(1, 3, H, W)
    grid = pixels_to_sampling_grid(pixel_grid(H, W)[:2].unsqueeze(0), H, W)
    mismatched = F.grid_sample(image, grid, mode="bilinear", align_corners=False)
    assert (mismatched - image).abs().max() > 0.05


def test_constant_depth_translation_shifts_by_analytic_pixels() -> None:
    # Target points at depth d moved by tx into the source camera project fx * tx / d pixels
    # to the right: u_src = u + fx * tx / d, v unchanged (kornia's depth-warper oracle).
    H, W, d = 12, 20, 4.0
    K = make_K(H, W)
    fx = float(K[0, 0, 0])
    shift_px = 3.0
    tx = shift_px * d / fx
    T_src_tgt = pose_vec_to_transform(torch.tensor([[tx, 0, 0, 0, 0, 0.0]]))
    depth = torch.full((1, 1, H, W), d)
    points_src = transform_points(T_src_tgt, backproject(depth, torch.linalg.inv(K)))
    pixels, _ = project(points_src, K)
    grid = pixel_grid(H, W)[:2]
    torch.testing.assert_close(
        pixels[0, 0] - grid[0], torch.full((H * W,), shift_px), atol=1e-4, rtol=0
    )
    torch.testing.assert_close(pixels[0, 1], grid[1], atol=1e-4, rtol=0)

    image = torch.rand(1, 3, H, W)
    warped, valid = warp_image(image, depth, T_src_tgt, K)
    s = int(shift_px)
    torch.testing.assert_close(warped[..., : W - s], image[..., s:], atol=1e-4, rtol=0)
    assert not valid[..., W - s + 1 :].any() and valid[..., : W - s].all()


def plane_scene(H: int = 96, W: int = 128, depth_m: float = 6.0):
    """Source texture, intrinsics, a motion and the cv2-rendered target of a fronto-parallel
    plane at ``depth_m`` in the target frame.

    For target points on the plane n^T X = d (n = z axis), X_src = R X + t n^T X / d, so
    target pixel p maps to source pixel H p with H = K (R + t n^T / d) K^-1. cv2 with
    WARP_INVERSE_MAP renders target(p) = source(H p): an oracle independent of our warp.
    """
    source = smooth_texture(H, W, seed=3)
    K = make_K(H, W, dtype=torch.float64)
    pose_vec = torch.tensor([[0.12, -0.05, 0.3, 0.01, -0.02, 0.015]], dtype=torch.float64)
    T_src_tgt = pose_vec_to_transform(pose_vec)
    R, t = T_src_tgt[0, :3, :3].numpy(), T_src_tgt[0, :3, 3].numpy()
    n = np.array([0.0, 0.0, 1.0])
    Kn = K[0].numpy()
    homography = Kn @ (R + np.outer(t, n) / depth_m) @ np.linalg.inv(Kn)
    target = cv2.warpPerspective(
        source,
        homography,
        (W, H),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return source, target, K.float(), T_src_tgt.float(), depth_m


def test_warp_matches_cv2_plane_homography() -> None:
    source, target, K, T_src_tgt, depth_m = plane_scene()
    H, W = target.shape[:2]
    depth = torch.full((1, 1, H, W), depth_m)
    warped, valid = warp_image(to_tensor(source), depth, T_src_tgt, K)
    interior = valid.clone()
    interior[..., :3, :] = False
    interior[..., -3:, :] = False
    interior[..., :3] = False
    interior[..., -3:] = False
    assert interior.float().mean() > 0.7
    diff = (warped - to_tensor(target)).abs().mean(dim=1, keepdim=True)[interior]
    # cv2 quantises sampling positions to 1/32 px (INTER_BITS = 5); on this smooth texture
    # that bounds the difference well below 5e-3.
    assert diff.mean() < 2e-3
    assert diff.max() < 1e-2


def test_photometric_loss_minimal_at_true_pose() -> None:
    source, target, K, T_src_tgt, depth_m = plane_scene()
    H, W = target.shape[:2]
    depth = torch.full((1, 1, H, W), depth_m)
    target_t = to_tensor(target)

    def loss_at(T: torch.Tensor) -> float:
        warped, valid = warp_image(to_tensor(source), depth, T, K)
        error = photometric_error(warped, target_t, ssim_weight=0.85)
        return float(error[valid].mean())

    true_loss = loss_at(T_src_tgt)
    assert true_loss < 1e-4
    for delta in ([0.05, 0, 0, 0, 0, 0], [0, 0, 0.3, 0, 0, 0], [0, 0, 0, 0, 0.02, 0]):
        perturbation = pose_vec_to_transform(torch.tensor([delta]))
        assert loss_at(perturbation @ T_src_tgt) > max(20 * true_loss, 1e-3)


def test_euler_order_matches_hand_derived_matrix() -> None:
    # R = Rx(a) Ry(b) Rz(c), multiplied out by hand:
    #   Ry Rz   = [[cb cc, -cb sc, sb], [sc, cc, 0], [-sb cc, sb sc, cb]]
    #   Rx(...) = row0 unchanged; row1 = ca*row1 - sa*row2; row2 = sa*row1 + ca*row2
    a, b, c = 0.3, -0.7, 1.1
    ca, sa, cb, sb, cc, sc = (
        math.cos(a),
        math.sin(a),
        math.cos(b),
        math.sin(b),
        math.cos(c),
        math.sin(c),
    )
    expected = torch.tensor(
        [
            [cb * cc, -cb * sc, sb],
            [ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb],
            [sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb],
        ],
        dtype=torch.float64,
    )
    R = euler_to_rotation(torch.tensor([[a, b, c]], dtype=torch.float64))[0]
    torch.testing.assert_close(R, expected, atol=1e-12, rtol=0)


def test_single_axis_rotations_are_right_handed() -> None:
    quarter = math.pi / 2
    y_axis = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    z_axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    x_axis = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    Rx = euler_to_rotation(torch.tensor([[quarter, 0, 0]], dtype=torch.float64))[0]
    Ry = euler_to_rotation(torch.tensor([[0, quarter, 0]], dtype=torch.float64))[0]
    Rz = euler_to_rotation(torch.tensor([[0, 0, quarter]], dtype=torch.float64))[0]
    torch.testing.assert_close(Rx @ y_axis, z_axis, atol=1e-12, rtol=0)
    torch.testing.assert_close(Ry @ z_axis, x_axis, atol=1e-12, rtol=0)
    torch.testing.assert_close(Rz @ x_axis, y_axis, atol=1e-12, rtol=0)


def test_pose_vector_layout_is_translation_then_euler() -> None:
    T = pose_vec_to_transform(torch.tensor([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0]]))
    torch.testing.assert_close(T[0, :3, 3], torch.tensor([1.0, 2.0, 3.0]))
    torch.testing.assert_close(T[0, :3, :3], torch.eye(3))
    T = pose_vec_to_transform(torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.5]]))
    torch.testing.assert_close(T[0, :3, 3], torch.zeros(3))
    torch.testing.assert_close(
        T[0, :2, :2],
        torch.tensor([[math.cos(0.5), -math.sin(0.5)], [math.sin(0.5), math.cos(0.5)]]),
    )


def test_transform_direction_maps_points_from_b_into_a() -> None:
    # Camera a sits 2 m in front of camera b (along b's z) and is yawed 90 degrees about y.
    # A point at z = 1 in b is 1 m behind a's origin along b's z; with Ry(90) mapping
    # a-coordinates into b (x_a -> -z_b), that point is at x_a = +1 in a.
    R_b_a = euler_to_rotation(torch.tensor([[0.0, math.pi / 2, 0.0]], dtype=torch.float64))
    T_b_a = make_transform(R_b_a, torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64))
    T_a_b = invert_transform(T_b_a)
    point_b = torch.tensor([[[0.0], [0.0], [1.0]]], dtype=torch.float64)
    point_a = transform_points(T_a_b, point_b)
    torch.testing.assert_close(
        point_a[0, :, 0], torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), atol=1e-12, rtol=0
    )


def test_se3_properties() -> None:
    T_a_b = pose_vec_to_transform(random_pose_vec(5, torch.float64, 2.0))
    T_b_c = pose_vec_to_transform(random_pose_vec(5, torch.float64, 2.0))
    T_c_d = pose_vec_to_transform(random_pose_vec(5, torch.float64, 2.0))
    identity = torch.eye(4, dtype=torch.float64).expand(5, 4, 4)
    torch.testing.assert_close(T_a_b @ invert_transform(T_a_b), identity)
    torch.testing.assert_close(invert_transform(T_a_b), torch.linalg.inv(T_a_b))
    torch.testing.assert_close(
        compose_transforms(compose_transforms(T_a_b, T_b_c), T_c_d),
        compose_transforms(T_a_b, compose_transforms(T_b_c, T_c_d)),
    )
    # T_c_a = inv(T_a_b @ T_b_c) = T_c_b @ T_b_a
    torch.testing.assert_close(
        invert_transform(compose_transforms(T_a_b, T_b_c)),
        invert_transform(T_b_c) @ invert_transform(T_a_b),
    )
    R = T_a_b[:, :3, :3]
    torch.testing.assert_close(
        R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(5, 3, 3)
    )
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(5, dtype=torch.float64))
    torch.testing.assert_close(euler_to_rotation(torch.zeros(1, 3)), torch.eye(3)[None])


def test_euler_and_pose_vector_round_trip() -> None:
    pose_vec = random_pose_vec(50, torch.float64, 1.2)  # |ry| < pi / 2
    torch.testing.assert_close(
        rotation_to_euler(euler_to_rotation(pose_vec[:, 3:])), pose_vec[:, 3:]
    )
    torch.testing.assert_close(transform_to_pose_vec(pose_vec_to_transform(pose_vec)), pose_vec)


def test_gradcheck_pose_vec_to_transform() -> None:
    pose_vec = random_pose_vec(2, torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(pose_vec_to_transform, (pose_vec,))


def test_gradcheck_warp_image() -> None:
    # 2x3x4 images as in the spec; random depth and pose keep sampling positions off the
    # integer lattice, where bilinear interpolation is differentiable.
    generator = torch.Generator().manual_seed(1)
    H, W = 3, 4
    image = torch.rand(2, 3, H, W, dtype=torch.float64, generator=generator).requires_grad_()
    depth = (
        torch.rand(2, 1, H, W, dtype=torch.float64, generator=generator) * 2 + 3
    ).requires_grad_()
    pose_vec = (
        torch.rand(2, 6, dtype=torch.float64, generator=generator) * 0.04 - 0.02
    ).requires_grad_()
    K = make_K(H, W, 2, torch.float64)

    def warp(image: torch.Tensor, depth: torch.Tensor, pose_vec: torch.Tensor) -> torch.Tensor:
        return warp_image(image, depth, pose_vec_to_transform(pose_vec), K)[0]

    assert torch.autograd.gradcheck(warp, (image, depth, pose_vec))


NAN_WARP_SCRIPT = """
import torch
from models.geometry import pose_vec_to_transform, warp_image
import sys; sys.path.insert(0, "tests")
from helpers import make_K
image = torch.rand(2, 3, 8, 10, requires_grad=True)
depth = torch.full((2, 1, 8, 10), 5.0, requires_grad=True)
pose_vec = torch.zeros(2, 6)
pose_vec[0, 2] = float("nan")  # sample 0 diverged; sample 1 is the identity
pose_vec.requires_grad_()
warped, valid = warp_image(image, depth, pose_vec_to_transform(pose_vec), make_K(8, 10, 2))
assert warped[0].isnan().all() and not valid[0].any(), "a lost warp must be NaN and invalid"
assert torch.allclose(warped[1], image[1], atol=1e-5), "the other sample is untouched"
warped.nan_to_num(0.0).sum().backward()  # the backward that crashed
assert image.grad.isfinite().all() and depth.grad[1].isfinite().all()
print("survived")
"""


def test_a_nan_pose_gives_a_nan_warp_instead_of_crashing_the_backward() -> None:
    """torch 2.13's CPU grid_sample backward segfaults on NaN sampling positions (a diverged
    pose net): the worker died instead of the collapse check raising. In a subprocess, so a
    regression fails this test instead of killing the test run."""
    result = subprocess.run(
        [sys.executable, "-c", NAN_WARP_SCRIPT],
        cwd=Path(__file__).resolve().parents[2],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0 and "survived" in result.stdout, result.stderr[-2000:]


def blob_image(height: int, width: int, center: tuple[float, float], sigma: float) -> torch.Tensor:
    """(1, 1, H, W) Gaussian blob centred at sub-pixel (u, v) in pixel-centre coordinates."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float64),
        torch.arange(width, dtype=torch.float64),
        indexing="ij",
    )
    blob = torch.exp(-((u - center[0]) ** 2 + (v - center[1]) ** 2) / (2 * sigma**2))
    return blob[None, None]


def centroid(image: torch.Tensor) -> tuple[float, float]:
    v, u = torch.meshgrid(
        torch.arange(image.shape[-2], dtype=image.dtype),
        torch.arange(image.shape[-1], dtype=image.dtype),
        indexing="ij",
    )
    mass = image[0, 0].sum()
    return float((u * image[0, 0]).sum() / mass), float((v * image[0, 0]).sum() / mass)


@pytest.mark.parametrize("size", [(60, 90), (150, 200)])  # shrink (antialiased) and enlarge
def test_resize_with_intrinsics_keeps_projections_consistent(size: tuple[int, int]) -> None:
    # Oracle: render a 3D point as a blob, resize the image, and find the blob again. Its
    # centroid must land where the scaled intrinsics project the same point.
    H, W = 120, 160
    K = make_K(H, W, dtype=torch.float64)
    point = torch.tensor([[[0.4], [-0.15], [5.0]]], dtype=torch.float64)
    pixel, _ = project(point, K)
    image = blob_image(H, W, (float(pixel[0, 0, 0]), float(pixel[0, 1, 0])), sigma=6.0)
    resized, K_resized = resize_with_intrinsics(image, K, size)
    expected, _ = project(point, K_resized)
    u, v = centroid(resized)
    assert abs(u - float(expected[0, 0, 0])) < 0.02
    assert abs(v - float(expected[0, 1, 0])) < 0.02
    # The naive rule c' = c * s (no half-pixel term) would be off by 0.5 * (s - 1) px.
    naive_u = float(K[0, 0, 0] * 0.4 / 5.0 + K[0, 0, 2]) * size[1] / W
    assert abs(naive_u - float(expected[0, 0, 0])) > 0.1


def test_crop_and_flip_intrinsics() -> None:
    H, W = 40, 60
    K = make_K(H, W, dtype=torch.float64)
    point = torch.tensor([[[0.3], [0.1], [4.0]]], dtype=torch.float64)
    pixel, _ = project(point, K)
    u, v = float(pixel[0, 0, 0]), float(pixel[0, 1, 0])
    image = blob_image(H, W, (u, v), sigma=2.0)

    crop = image[..., 5:35, 7:50]
    cropped_pixel, _ = project(point, crop_intrinsics(K, left=7, top=5))
    cu, cv = centroid(crop)
    assert abs(cu - float(cropped_pixel[0, 0, 0])) < 1e-3
    assert abs(cv - float(cropped_pixel[0, 1, 0])) < 1e-3

    # The flipped image shows the mirrored point (-x, y, z) through the flipped intrinsics.
    flipped = torch.flip(image, dims=[-1])
    mirrored = point * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64).view(1, 3, 1)
    flipped_pixel, _ = project(mirrored, flip_intrinsics(K, W))
    fu, fv = centroid(flipped)
    assert abs(fu - float(flipped_pixel[0, 0, 0])) < 1e-3
    assert abs(fv - float(flipped_pixel[0, 1, 0])) < 1e-3


def test_mirror_pose_vec_is_the_motion_seen_through_a_mirror() -> None:
    """M T M, M = diag(-1, 1, 1): the same map a mirrored image pair's true motion follows."""
    torch.manual_seed(0)
    pose_vec = torch.randn(16, 6, dtype=torch.float64) * 0.3
    M = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=torch.float64))
    expected = M @ pose_vec_to_transform(pose_vec) @ M
    torch.testing.assert_close(pose_vec_to_transform(mirror_pose_vec(pose_vec)), expected)
    torch.testing.assert_close(mirror_pose_vec(mirror_pose_vec(pose_vec)), pose_vec)
    # The mirrored motion moves mirrored points: M T M (M p) = M (T p).
    points = torch.randn(16, 3, 5, dtype=torch.float64)
    moved = transform_points(pose_vec_to_transform(pose_vec), points)
    mirror3 = M[:3, :3]
    torch.testing.assert_close(
        transform_points(pose_vec_to_transform(mirror_pose_vec(pose_vec)), mirror3 @ points),
        mirror3 @ moved,
    )
