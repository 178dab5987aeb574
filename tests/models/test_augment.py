"""Noise patches (paper section 3.4), colour jitter and the whole-sample mirror."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from helpers import make_K

from models.augment import (
    ColorJitterSpec,
    NoisePatchSpec,
    apply_noise_patches,
    apply_noise_patches_to_pair,
    color_jitter,
    draw_squares,
    patch_side_range,
    sample_patch_masks,
)
from models.geometry import transform_to_pose_vec
from models.sample_transforms import (
    mirror_samples,
    retarget_to_first_frame,
    reversal_permutation,
    reverse_samples,
    rotation_pairs,
)

PAPER_PATCHES = NoisePatchSpec(
    coverage=(0.2, 0.4), side_px=(80, 100), reference_size=320, probability=1.0
)


def test_patch_coverage_stays_inside_configured_range_over_many_draws() -> None:
    generator = torch.Generator().manual_seed(0)
    masks = sample_patch_masks(400, 320, 320, PAPER_PATCHES, generator=generator)
    coverage = masks.float().mean(dim=(1, 2, 3))
    assert float(coverage.min()) >= 0.2
    assert float(coverage.max()) <= 0.4
    # The drawn target is U(0.2, 0.4); coverage overshoots it by at most part of one patch,
    # so the spread must fill the range rather than pile up at one end.
    assert float(coverage.min()) < 0.23 and float(coverage.max()) > 0.37
    assert 0.28 < float(coverage.mean()) < 0.35


def test_patch_sides_follow_configured_range_and_scale_with_resolution() -> None:
    # At 320x320 sides are 80..100 px; at 128x128 they scale by area to 32..40 px.
    for size, (low, high) in ((320, (80, 100)), (128, (32, 40))):
        assert patch_side_range(PAPER_PATCHES, size, size) == (low, high)
        top, left, side = draw_squares(
            2000, size, size, (low, high), generator=torch.Generator().manual_seed(1)
        )
        assert int(side.min()) == low and int(side.max()) == high
        assert abs(float(side.float().mean()) - (low + high) / 2) < 1.0
        assert int(top.min()) >= 0 and int((top + side).max()) <= size
        assert int(left.min()) >= 0 and int((left + side).max()) <= size
        # Placement is uniform over the valid corners: both extremes are reachable.
        assert int(top.min()) < 5 and int((top + side).max()) > size - 5


def test_masks_are_unions_of_in_range_squares() -> None:
    # A coverage target below one square's area stops after one square; cv2's connected
    # components (an independent oracle) must then find a single square of a drawn side.
    spec = NoisePatchSpec(
        coverage=(0.01, 0.1), side_px=(80, 100), reference_size=320, probability=1.0
    )
    masks = sample_patch_masks(50, 320, 320, spec, generator=torch.Generator().manual_seed(4))
    for mask in masks[:, 0].numpy().astype(np.uint8):
        count, _, stats, _ = cv2.connectedComponentsWithStats(mask)
        assert count == 2  # background + one square
        width, height = stats[1, cv2.CC_STAT_WIDTH], stats[1, cv2.CC_STAT_HEIGHT]
        assert width == height and 80 <= width <= 100
        assert stats[1, cv2.CC_STAT_AREA] == width * height


def test_probability_zero_draws_no_patches() -> None:
    masks = sample_patch_masks(20, 64, 64, PAPER_PATCHES._replace(probability=0.0))
    assert not masks.any()


def test_noise_patches_share_mask_and_fill_within_range() -> None:
    generator = torch.Generator().manual_seed(2)
    rgb = torch.full((3, 3, 64, 64), 0.5)
    depth = torch.linspace(0.5, 2.0, 64 * 64).reshape(1, 1, 64, 64).repeat(3, 1, 1, 1)
    new_rgb, new_depth, mask = apply_noise_patches(rgb, depth, PAPER_PATCHES, generator=generator)
    assert new_depth is not None
    keep = ~mask
    assert torch.equal(new_rgb[keep.expand_as(rgb)], rgb[keep.expand_as(rgb)])
    assert torch.equal(new_depth[keep], depth[keep])
    noise_rgb = new_rgb[mask.expand_as(rgb)]
    assert float(noise_rgb.min()) >= 0.0 and float(noise_rgb.max()) <= 1.0
    assert float(noise_rgb.std()) > 0.25  # uniform noise (std 0.289), not a constant fill
    noise_depth = new_depth[mask]
    assert float(noise_depth.min()) >= 0.5 and float(noise_depth.max()) <= 2.0
    # Inputs are not modified in place.
    assert torch.equal(rgb, torch.full((3, 3, 64, 64), 0.5))


def test_color_jitter_is_shared_across_frames_and_bounded() -> None:
    spec = ColorJitterSpec(brightness=0.2, contrast=0.2, saturation=0.2, hue=0.1, probability=1.0)
    frame = torch.rand(4, 1, 3, 16, 16)
    images = frame.repeat(1, 3, 1, 1, 1)  # three identical frames per sample
    out = color_jitter(images, spec, generator=torch.Generator().manual_seed(0))
    assert out.shape == images.shape
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    torch.testing.assert_close(out[:, 0], out[:, 1])  # one draw per sample
    torch.testing.assert_close(out[:, 0], out[:, 2])
    assert not torch.allclose(out, images)
    untouched = color_jitter(images, spec._replace(probability=0.0))
    assert torch.equal(untouched, images)


def test_color_jitter_identity_at_zero_strength() -> None:
    spec = ColorJitterSpec(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0, probability=1.0)
    images = torch.rand(2, 3, 3, 8, 8)
    torch.testing.assert_close(color_jitter(images, spec), images, atol=1e-5, rtol=0)


def test_mirror_samples_flips_every_frame_and_the_intrinsics_of_the_drawn_samples() -> None:
    B, N, H, W = 64, 2, 6, 10
    tgt, ctx = torch.rand(B, 3, H, W), torch.rand(B, N, 3, H, W)
    K = make_K(H, W, B)
    K[:, 0, 2] = torch.linspace(3.0, 5.0, B)  # off-centre principal points: cx must move
    out_tgt, out_ctx, out_K, flip = mirror_samples(
        tgt, ctx, K, 0.5, generator=torch.Generator().manual_seed(0)
    )
    assert 16 < int(flip.sum()) < 48  # about half of 64
    for i in range(B):
        if flip[i]:
            assert torch.equal(out_tgt[i], tgt[i].flip(-1))
            assert torch.equal(out_ctx[i], ctx[i].flip(-1))  # the same for every frame
            assert float(out_K[i, 0, 2]) == float(W - 1 - K[i, 0, 2])
            assert torch.equal(out_K[i, 1:], K[i, 1:]) and out_K[i, 0, 0] == K[i, 0, 0]
        else:
            assert torch.equal(out_tgt[i], tgt[i]) and torch.equal(out_ctx[i], ctx[i])
            assert torch.equal(out_K[i], K[i])
    assert not mirror_samples(tgt, ctx, K, 0.0)[3].any()
    assert mirror_samples(tgt, ctx, K, 1.0)[3].all()


def test_reverse_samples_swaps_opposite_contexts_of_the_drawn_samples() -> None:
    B, H, W = 64, 4, 6
    ctx = torch.rand(B, 4, 3, H, W)  # offsets (-2, -1, 1, 2)
    out, flip = reverse_samples(
        ctx, (-2, -1, 1, 2), 0.5, generator=torch.Generator().manual_seed(0)
    )
    assert 16 < int(flip.sum()) < 48
    for i in range(B):
        expected = ctx[i, [3, 2, 1, 0]] if flip[i] else ctx[i]
        assert torch.equal(out[i], expected)
    assert not reverse_samples(ctx, (-2, -1, 1, 2), 0.0)[1].any()
    assert torch.equal(reverse_samples(ctx[:, 1:3], (-1, 1), 1.0)[0], ctx[:, [2, 1]])


def test_reversal_needs_an_opposite_for_every_offset() -> None:
    assert reversal_permutation((1, -1)) == [1, 0]
    with pytest.raises(ValueError, match=r"\[2\] in \[-1, 1, 2\] have no opposite"):
        reversal_permutation((-1, 1, 2))


def test_retarget_moves_the_drawn_samples_onto_their_earliest_frame() -> None:
    B, H, W = 64, 4, 6
    tgt, ctx = torch.rand(B, 3, H, W), torch.rand(B, 4, 3, H, W)  # offsets (-2, -1, 1, 2)
    out_tgt, out_ctx, offsets, draw = retarget_to_first_frame(
        tgt, ctx, (-2, -1, 1, 2), 0.5, generator=torch.Generator().manual_seed(0)
    )
    assert 16 < int(draw.sum()) < 48
    for i in range(B):
        if draw[i]:  # target t-2; contexts t (in t-2's place), t-1, t+1, t+2
            assert torch.equal(out_tgt[i], ctx[i, 0])
            assert torch.equal(out_ctx[i], torch.stack([tgt[i], *ctx[i, 1:]]))
            assert offsets[i].tolist() == [2, 1, 3, 4]
        else:
            assert torch.equal(out_tgt[i], tgt[i]) and torch.equal(out_ctx[i], ctx[i])
            assert offsets[i].tolist() == [-2, -1, 1, 2]
    assert not retarget_to_first_frame(tgt, ctx, (-2, -1, 1, 2), 0.0)[3].any()
    _, moved, offsets, _ = retarget_to_first_frame(tgt, ctx[:, 1:3], (-1, 1), 1.0)
    assert torch.equal(moved[:, 0], tgt) and offsets.unique().tolist() == [1, 2]
    with pytest.raises(ValueError, match="a context before the target"):
        retarget_to_first_frame(tgt, ctx[:, 2:], (1, 2), 0.5)


def _pair(seed: int) -> tuple[tuple[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
    generator = torch.Generator().manual_seed(seed)
    first = (
        torch.rand(6, 3, 64, 64, generator=generator),
        torch.rand(6, 1, 64, 64, generator=generator),
    )
    second = (
        torch.rand(6, 3, 64, 64, generator=generator),
        torch.rand(6, 1, 64, 64, generator=generator),
    )
    return first, second


def _changed(before: torch.Tensor, after: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W) bool: pixels where any channel differs."""
    return (before != after).any(dim=1, keepdim=True)


def test_pair_mask_hides_the_same_pixels_in_both_frames_with_different_noise() -> None:
    first, second = _pair(0)
    spec = PAPER_PATCHES._replace(pair_patches="same_pixels")
    out_a, out_b = apply_noise_patches_to_pair(
        first, second, spec, generator=torch.Generator().manual_seed(5)
    )
    hidden_a, hidden_b = _changed(first[0], out_a[0]), _changed(second[0], out_b[0])
    assert torch.equal(hidden_a, hidden_b)
    assert torch.equal(hidden_a, _changed(first[1], out_a[1]))  # RGB and depth alike
    coverage = hidden_a.float().mean(dim=(1, 2, 3))
    assert float(coverage.min()) >= 0.2 and float(coverage.max()) <= 0.4
    noise_a, noise_b = (
        out_a[0][hidden_a.expand_as(out_a[0])],
        out_b[0][hidden_b.expand_as(out_b[0])],
    )
    assert not torch.equal(noise_a, noise_b)


def test_frame_masks_are_drawn_independently_and_as_two_single_frame_calls() -> None:
    first, second = _pair(1)
    out_a, out_b = apply_noise_patches_to_pair(
        first, second, PAPER_PATCHES, generator=torch.Generator().manual_seed(6)
    )
    hidden_a, hidden_b = _changed(first[0], out_a[0]), _changed(second[0], out_b[0])
    assert not torch.equal(hidden_a, hidden_b)
    # Hidden in at least one frame: well above one frame's coverage (the union of two
    # independent 20-40 % masks).
    assert float((hidden_a | hidden_b).float().mean()) > 0.4
    # The same random stream as two apply_noise_patches calls (runs from before pair_patches
    # existed reproduce).
    generator = torch.Generator().manual_seed(6)
    rgb_a, depth_a, _ = apply_noise_patches(*first, PAPER_PATCHES, generator=generator)
    rgb_b, depth_b, _ = apply_noise_patches(*second, PAPER_PATCHES, generator=generator)
    for got, expected in zip((*out_a, *out_b), (rgb_a, depth_a, rgb_b, depth_b), strict=True):
        assert torch.equal(got, expected)


def test_an_unknown_pair_patches_mode_is_refused() -> None:
    first, second = _pair(2)
    with pytest.raises(ValueError, match="pair_patches"):
        apply_noise_patches_to_pair(first, second, PAPER_PATCHES._replace(pair_patches="sample"))


def test_same_noise_puts_identical_patches_on_both_frames() -> None:
    first, second = _pair(3)
    spec = PAPER_PATCHES._replace(pair_patches="same_noise")
    out_a, out_b = apply_noise_patches_to_pair(
        first, second, spec, generator=torch.Generator().manual_seed(7)
    )
    hidden = _changed(first[0], out_a[0])
    assert torch.equal(hidden, _changed(second[0], out_b[0]))
    coverage = hidden.float().mean(dim=(1, 2, 3))
    assert float(coverage.min()) >= 0.2 and float(coverage.max()) <= 0.4
    rgb_hidden = hidden.expand_as(out_a[0])
    assert torch.equal(out_a[0][rgb_hidden], out_b[0][rgb_hidden])  # no motion in a patch
    assert float(out_a[0][rgb_hidden].std()) > 0.25  # still uniform noise
    # Depth: the same draws, each scaled to its own frame's depth range.
    units = []
    for (_, depth), (_, new) in ((first, out_a), (second, out_b)):
        low = depth.amin(dim=(1, 2, 3), keepdim=True)
        high = depth.amax(dim=(1, 2, 3), keepdim=True)
        units.append(((new - low) / (high - low))[hidden])
    assert float(units[0].min()) >= 0.0 and float(units[0].max()) <= 1.0
    torch.testing.assert_close(units[0], units[1])


def test_rotation_pairs_turn_the_camera_by_the_drawn_yaw_and_hide_the_tell_tale_band() -> None:
    H = W = 96
    K = torch.tensor([[[60.0, 0, 47.5], [0, 60.0, 47.5], [0, 0, 1]]]).expand(4, 3, 3)
    v, u = torch.meshgrid(torch.arange(H).float(), torch.arange(W).float(), indexing="ij")
    dot = torch.exp(-((u - 30) ** 2 + (v - 40) ** 2) / 6).expand(4, 3, H, W)  # a bright dot
    pairs, turned = rotation_pairs(
        dot, K, math.radians(4.0), extra=dot[:, :1], generator=torch.Generator().manual_seed(0)
    )
    yaw = transform_to_pose_vec(pairs.T_second_first)
    assert yaw[:, [0, 1, 2, 3, 5]].abs().max() < 1e-6  # a pure yaw, no translation
    assert yaw[:, 4].abs().max() <= math.radians(4.0) and yaw[:, 4].std() > 0
    # The dot sits where the turned camera sees the dot's ray: K R K^-1 p.
    seen = pairs.second[:, 0] * ~pairs.band[:, 0]
    centre_u = (seen * u).sum(dim=(1, 2)) / seen.sum(dim=(1, 2))
    ray = torch.linalg.inv(K[0]) @ torch.tensor([30.0, 40.0, 1.0])
    for i in range(4):
        expected = K[0] @ pairs.T_second_first[i, :3, :3] @ ray
        assert abs(float(centre_u[i]) - float(expected[0] / expected[2])) < 0.1
    # The band: the same pixels for every drawn yaw, filled alike in both images.
    assert pairs.band.any() and (pairs.band == pairs.band[:1]).all()
    assert (pairs.first[pairs.band.expand_as(pairs.first)] == 0.5).all()
    assert (pairs.second[pairs.band.expand_as(pairs.second)] == 0.5).all()
    assert turned is not None and turned.shape == (4, 2, 1, H, W)
    torch.testing.assert_close(turned[:, 1, 0] * ~pairs.band[:, 0], seen, atol=1e-6, rtol=0)
