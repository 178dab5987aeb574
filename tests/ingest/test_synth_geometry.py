"""The synthetic world's truth is true: GT depth + GT pose warp frame t+1 onto frame t.

Checked twice: through ``models.geometry.warp_image`` and through an independent numpy
back-projection sampled with ``cv2.remap``, so the renderer and our geometry cannot agree by
sharing a bug. Occlusions are found in numpy by comparing the projected depth with the
source frame's GT depth.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from ingest.synthetic import SynthConfig, make_sequence, render_sequence
from models.geometry import warp_image

WIDTH, HEIGHT = 160, 128
NUM_FRAMES = 8
MAX_MEDIAN_ERROR = 0.02  # the bound, on [0, 1] intensities
# A depth mismatch beyond this (relative) means the point is hidden in the source frame.
OCCLUSION_TOLERANCE = 0.02
PERTURB_YAW_RAD = np.deg2rad(1.0)
PERTURB_SHIFT_M = 0.3


def _render(config: SynthConfig) -> dict:
    sequence = make_sequence(config, 0)
    frames = list(render_sequence(sequence))
    return {"K": sequence.camera.K, "poses": sequence.path.poses, "frames": frames}


@pytest.fixture(scope="module")
def drive() -> dict:
    """A static procedural world, driving without stops (every pair of frames has motion)."""
    return _render(
        SynthConfig(
            num_sequences=1,
            num_frames=NUM_FRAMES,
            width=WIDTH,
            height=HEIGHT,
            seed=11,
            num_movers=0,
            stop_every_s=0.0,
        )
    )


def relative_pose(poses: np.ndarray, tgt: int, src: int) -> np.ndarray:
    """T_src_tgt = inv(T_world_src) @ T_world_tgt."""
    return np.linalg.inv(poses[src]) @ poses[tgt]


def perturbed(T: np.ndarray) -> list[np.ndarray]:
    """The relative pose with a small extra yaw, and with a small extra sideways shift."""
    c, s = np.cos(PERTURB_YAW_RAD), np.sin(PERTURB_YAW_RAD)
    yawed = T.copy()
    yawed[:3, :3] = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ T[:3, :3]
    shifted = T.copy()
    shifted[0, 3] += PERTURB_SHIFT_M
    return [yawed, shifted]


def numpy_projection(
    depth: np.ndarray, K: np.ndarray, T_src_tgt: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel (u, v) and z of every target pixel seen from the source camera (plain numpy).

    ``X = d K^-1 [u v 1]``, ``X_src = R X + t``, ``u_src = fx X/Z + cx``.
    """
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    points = np.stack([(u - cx) / fx * depth, (v - cy) / fy * depth, depth.astype(np.float64)])
    moved = np.einsum("ij,jhw->ihw", T_src_tgt[:3, :3], points) + T_src_tgt[:3, 3, None, None]
    z = moved[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return fx * moved[0] / z + cx, fy * moved[1] / z + cy, z


def static_visible(
    frames: list, K: np.ndarray, T_src_tgt: np.ndarray, tgt: int, src: int
) -> np.ndarray:
    """(H, W) bool: target pixels with depth, static, inside the source and not occluded."""
    depth_t, depth_s = frames[tgt].depth, frames[src].depth
    u, v, z = numpy_projection(depth_t, K, T_src_tgt)
    H, W = depth_t.shape
    inside = (depth_t > 0) & (z > 0.1) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    ui = np.clip(np.rint(np.nan_to_num(u)), 0, W - 1).astype(int)
    vi = np.clip(np.rint(np.nan_to_num(v)), 0, H - 1).astype(int)
    seen = depth_s[vi, ui]
    visible = (seen > 0) & (np.abs(seen - z) < OCCLUSION_TOLERANCE * z)
    return inside & visible & ~frames[tgt].dynamic & ~frames[src].dynamic


def to_unit(frame) -> np.ndarray:
    return frame.rgb.astype(np.float32) / 255.0


def warp_with_models(
    frames: list, K: np.ndarray, T_src_tgt: np.ndarray, tgt: int, src: int
) -> tuple[np.ndarray, np.ndarray]:
    """Source warped into the target by models.geometry; returns (H, W, 3) and valid mask."""
    image = torch.from_numpy(to_unit(frames[src])).permute(2, 0, 1)[None]
    depth = torch.from_numpy(frames[tgt].depth)[None, None]
    warped, valid = warp_image(
        image, depth, torch.from_numpy(T_src_tgt).float()[None], torch.from_numpy(K).float()[None]
    )
    return warped[0].permute(1, 2, 0).numpy(), valid[0, 0].numpy()


def warp_with_remap(
    frames: list, K: np.ndarray, T_src_tgt: np.ndarray, tgt: int, src: int
) -> np.ndarray:
    """Source warped into the target by cv2.remap on a numpy sampling map."""
    u, v, _ = numpy_projection(frames[tgt].depth, K, T_src_tgt)
    map_x = np.nan_to_num(u, nan=-1.0).astype(np.float32)
    map_y = np.nan_to_num(v, nan=-1.0).astype(np.float32)
    return cv2.remap(
        to_unit(frames[src]), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def median_error(warped: np.ndarray, target: np.ndarray, mask: np.ndarray) -> float:
    return float(np.median(np.abs(warped - target).mean(-1)[mask]))


PAIRS = [(0, 1), (3, 4), (6, 5)]


@pytest.mark.parametrize(("tgt", "src"), PAIRS)
def test_gt_warp_through_models_geometry_reproduces_target(drive: dict, tgt: int, src: int) -> None:
    K, poses, frames = drive["K"], drive["poses"], drive["frames"]
    T = relative_pose(poses, tgt, src)
    assert np.linalg.norm(T[:3, 3]) > 0.3, "the pair must have real motion"
    mask = static_visible(frames, K, T, tgt, src)
    warped, valid = warp_with_models(frames, K, T, tgt, src)
    mask &= valid
    assert mask.mean() > 0.4, "most of the image must be testable"
    error = median_error(warped, to_unit(frames[tgt]), mask)
    assert error < MAX_MEDIAN_ERROR
    for wrong in perturbed(T):
        wrong_warp, wrong_valid = warp_with_models(frames, K, wrong, tgt, src)
        wrong_error = median_error(wrong_warp, to_unit(frames[tgt]), mask & wrong_valid)
        assert wrong_error > 2.0 * error
        assert wrong_error > error + 0.005


@pytest.mark.parametrize(("tgt", "src"), PAIRS)
def test_gt_warp_through_cv2_remap_reproduces_target(drive: dict, tgt: int, src: int) -> None:
    K, poses, frames = drive["K"], drive["poses"], drive["frames"]
    T = relative_pose(poses, tgt, src)
    mask = static_visible(frames, K, T, tgt, src)
    error = median_error(warp_with_remap(frames, K, T, tgt, src), to_unit(frames[tgt]), mask)
    assert error < MAX_MEDIAN_ERROR
    for wrong in perturbed(T):
        wrong_error = median_error(
            warp_with_remap(frames, K, wrong, tgt, src), to_unit(frames[tgt]), mask
        )
        assert wrong_error > 2.0 * error


def test_the_two_warps_agree_with_each_other(drive: dict) -> None:
    """Both bilinear warps of the same pixel map: equal up to float rounding."""
    K, poses, frames = drive["K"], drive["poses"], drive["frames"]
    T = relative_pose(poses, 2, 3)
    mask = static_visible(frames, K, T, 2, 3)
    ours, valid = warp_with_models(frames, K, T, 2, 3)
    oracle = warp_with_remap(frames, K, T, 2, 3)
    assert np.median(np.abs(ours - oracle)[mask & valid]) < 2e-3


def test_depth_is_z_depth_of_the_road_under_the_camera(drive: dict) -> None:
    """Hand arithmetic: a pixel on the optical axis' column, looking down at the flat-ish road.

    The camera is 1.65 m above the road; the ray through row v meets a road plane under a
    level camera at z = 1.65 fy / (v - cy). The procedural first pose is the identity and the
    road there is within a few cm of flat, so the GT depth must match to 2 %.
    """
    K, frames = drive["K"], drive["frames"]
    fy, cy = K[1, 1], K[1, 2]
    column = WIDTH // 2
    for row in (HEIGHT - 1, HEIGHT - 10, int(cy + 20)):
        expected = 1.65 * fy / (row - cy)
        assert frames[0].depth[row, column] == pytest.approx(expected, rel=0.02)


def test_gt_warp_on_a_real_kitti_trajectory() -> None:
    """Real speed, pitch and roll: frames of KITTI 00 from frame 100 on."""
    data = _render(
        SynthConfig(
            num_sequences=1,
            num_frames=3,
            width=WIDTH,
            height=HEIGHT,
            seed=5,
            num_movers=0,
            path="kitti",
            kitti_sequences=("00",),
            kitti_start=100,
        )
    )
    K, poses, frames = data["K"], data["poses"], data["frames"]
    for tgt, src in ((1, 0), (1, 2)):
        T = relative_pose(poses, tgt, src)
        mask = static_visible(frames, K, T, tgt, src)
        warped, valid = warp_with_models(frames, K, T, tgt, src)
        assert median_error(warped, to_unit(frames[tgt]), mask & valid) < MAX_MEDIAN_ERROR
        remapped = warp_with_remap(frames, K, T, tgt, src)
        assert median_error(remapped, to_unit(frames[tgt]), mask) < MAX_MEDIAN_ERROR


def test_moving_objects_break_the_static_warp_where_the_mask_says() -> None:
    """With moving cars, GT ego-motion explains static pixels but not the cars' pixels."""
    data = _render(
        SynthConfig(
            num_sequences=1,
            num_frames=30,
            width=WIDTH,
            height=HEIGHT,
            seed=2,
            num_movers=3,
            stop_every_s=0.0,
        )
    )
    K, poses, frames = data["K"], data["poses"], data["frames"]
    dynamic_error, static_error = [], []
    for tgt in range(len(frames) - 1):
        T = relative_pose(poses, tgt, tgt + 1)
        warped = warp_with_remap(frames, K, T, tgt, tgt + 1)
        diff = np.abs(warped - to_unit(frames[tgt])).mean(-1)
        moving = frames[tgt].dynamic & (frames[tgt].depth > 0)
        static_error.append(np.median(diff[static_visible(frames, K, T, tgt, tgt + 1)]))
        if moving.sum() > 20:
            dynamic_error.append(np.median(diff[moving]))
    assert dynamic_error, "moving cars must be visible in some frames"
    assert max(static_error) < MAX_MEDIAN_ERROR
    assert np.median(dynamic_error) > 2.0 * np.median(static_error)
