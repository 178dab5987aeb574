"""Objective: SSIM, photometric error, auto-mask + min reprojection, smoothness, multi-scale."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from helpers import make_K, smooth_texture, to_tensor

from models.geometry import pose_vec_to_transform, warp_image
from models.losses import (
    SSIM_C1,
    SSIM_C2,
    block_mean,
    block_mean_adjoint,
    edge_aware_smoothness,
    min_reprojection,
    multiscale_loss,
    per_source_photometric_errors,
    photometric_error,
    sources_to_compare,
    ssim,
    ssim_dissimilarity,
)


def numpy_ssim_pixel(x: np.ndarray, y: np.ndarray, row: int, col: int) -> float:
    """Independent SSIM of one interior pixel from its 3x3 neighbourhood (population stats)."""
    px = x[row - 1 : row + 2, col - 1 : col + 2].astype(np.float64)
    py = y[row - 1 : row + 2, col - 1 : col + 2].astype(np.float64)
    mx, my = px.mean(), py.mean()
    vx, vy = ((px - mx) ** 2).mean(), ((py - my) ** 2).mean()
    cov = ((px - mx) * (py - my)).mean()
    return (
        (2 * mx * my + SSIM_C1)
        * (2 * cov + SSIM_C2)
        / ((mx**2 + my**2 + SSIM_C1) * (vx + vy + SSIM_C2))
    )


def test_ssim_of_image_with_itself_is_one_and_dissimilarity_zero() -> None:
    x = torch.rand(2, 3, 16, 20)
    torch.testing.assert_close(ssim(x, x), torch.ones_like(x), atol=1e-5, rtol=0)
    assert float(ssim_dissimilarity(x, x).abs().max()) < 1e-5
    assert float(photometric_error(x, x, ssim_weight=0.85).abs().max()) < 1e-5


def test_ssim_matches_numpy_3x3_block_filter() -> None:
    rng = np.random.default_rng(0)
    x = rng.random((12, 14)).astype(np.float32)
    y = np.clip(x + 0.2 * rng.standard_normal((12, 14)), 0, 1).astype(np.float32)
    ours = ssim(torch.from_numpy(x)[None, None], torch.from_numpy(y)[None, None])[0, 0]
    for row, col in [(1, 1), (5, 7), (10, 12)]:
        assert abs(float(ours[row, col]) - numpy_ssim_pixel(x, y, row, col)) < 1e-5


def test_ssim_dissimilarity_range_and_symmetry() -> None:
    x, y = torch.rand(1, 3, 10, 10), torch.rand(1, 3, 10, 10)
    d = ssim_dissimilarity(x, y)
    assert float(d.min()) >= 0.0 and float(d.max()) <= 1.0
    torch.testing.assert_close(d, ssim_dissimilarity(y, x))
    torch.testing.assert_close(
        photometric_error(x, y, ssim_weight=0.85), photometric_error(y, x, ssim_weight=0.85)
    )


def test_photometric_error_weights_ssim_and_l1() -> None:
    # Hand arithmetic: two constant images 0.2 apart. Both are flat, so sigma = 0 and
    # SSIM = (2*0.3*0.5 + C1) / (0.3^2 + 0.5^2 + C1) = (0.3 + C1) / (0.34 + C1).
    # float64: in float32, pool(x^2) - mu^2 leaves ~1e-8 of cancellation noise in sigma.
    x = torch.full((1, 3, 6, 6), 0.3, dtype=torch.float64)
    y = torch.full((1, 3, 6, 6), 0.5, dtype=torch.float64)
    ssim_value = (0.3 + SSIM_C1) / (0.34 + SSIM_C1)
    expected = 0.85 * (1 - ssim_value) / 2 + 0.15 * 0.2
    error = photometric_error(x, y, ssim_weight=0.85)
    assert error.shape == (1, 1, 6, 6)
    torch.testing.assert_close(error, torch.full_like(error, expected), atol=1e-12, rtol=0)


def test_min_reprojection_picks_per_pixel_minimum_and_flags_automask() -> None:
    warped = torch.tensor([[[[0.5, 0.1]], [[0.2, 0.4]]]])  # (B=1, N=2, H=1, W=2)
    identity = torch.tensor([[[[0.3, 0.9]], [[0.8, 0.05]]]])
    result = min_reprojection(warped, identity, tie_break_std=0.0)
    torch.testing.assert_close(result.loss_map, torch.tensor([[[[0.2, 0.05]]]]))
    assert result.automask.tolist() == [[[[True, False]]]]  # pixel 1: identity of source 2
    assert result.source_index.tolist() == [[[[1, 1]]]]


def test_automask_selects_identity_on_a_static_pair() -> None:
    # A static pair (source == target): the unwarped source reproduces the target, while any
    # non-identity warp with a wrong depth does not, so the identity term wins everywhere
    # apart from pixels where the warp happens to match within the tie-break noise.
    H, W = 48, 64
    target = to_tensor(smooth_texture(H, W, seed=5, octaves=5))
    sources = target.unsqueeze(1).repeat(1, 2, 1, 1, 1)  # (1, 2, 3, H, W)
    K = make_K(H, W)
    depth = torch.rand(1, 1, H, W) * 5 + 2
    T = pose_vec_to_transform(
        torch.tensor([[0.3, 0.0, 0.5, 0.0, 0.03, 0.0], [-0.2, 0.1, -0.4, 0.02, 0.0, 0.0]])
    )
    warped = torch.stack(
        [warp_image(sources[:, i], depth, T[i : i + 1], K)[0] for i in range(2)], dim=1
    )
    warped_errors = per_source_photometric_errors(warped, target, ssim_weight=0.85)
    identity_errors = per_source_photometric_errors(sources, target, ssim_weight=0.85)
    result = min_reprojection(
        warped_errors, identity_errors, generator=torch.Generator().manual_seed(0)
    )
    assert float(result.automask.float().mean()) < 0.01
    assert float(result.loss_map.abs().max()) < 1e-4


def test_tie_break_noise_is_on_identity_only_and_reproducible() -> None:
    errors = torch.zeros(1, 2, 8, 8)
    first = min_reprojection(errors, errors.clone(), generator=torch.Generator().manual_seed(3))
    second = min_reprojection(errors, errors.clone(), generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(first.loss_map, second.loss_map)
    # Ties are broken by noise of std 1e-5: the minimum is the identity where its noise is
    # negative, otherwise the (zero) warped error.
    assert float(first.loss_map.max()) == 0.0
    assert float(first.loss_map.min()) > -1e-4
    assert 0.0 < float(first.automask.float().mean()) < 1.0


def test_smoothness_zero_for_constant_disparity_and_edge_aware() -> None:
    image = torch.rand(2, 3, 20, 24)
    assert float(edge_aware_smoothness(torch.full((2, 1, 20, 24), 0.3), image)) == 0.0
    # A disparity step is cheaper where the image has an edge at the same place.
    disp = torch.ones(1, 1, 20, 24)
    disp[..., 12:] = 2.0
    flat = torch.full((1, 3, 20, 24), 0.5)
    edge = flat.clone()
    edge[..., 12:] = 1.0
    assert float(edge_aware_smoothness(disp, edge)) < float(edge_aware_smoothness(disp, flat))
    # Mean normalisation: the term is invariant to the scale of the inverse depth.
    ramp = torch.linspace(1, 2, 24).expand(1, 1, 20, 24)
    torch.testing.assert_close(
        edge_aware_smoothness(ramp, flat), edge_aware_smoothness(7.0 * ramp, flat)
    )


def test_multiscale_loss_combines_terms_with_scale_weights() -> None:
    B, N, H, W = 1, 2, 12, 16
    target = torch.rand(B, 3, H, W)
    warped = [torch.rand(B, N, 3, H, W) for _ in range(4)]
    inv_depths = [torch.rand(B, 1, H, W) + 0.5 for _ in range(4)]
    terms = multiscale_loss(
        target,
        torch.rand(B, N, 3, H, W),
        warped,
        inv_depths,
        ssim_weight=0.85,
        smoothness_weight=0.1,
        automask=False,
    )
    photometric = torch.stack(
        [
            per_source_photometric_errors(w, target, ssim_weight=0.85).min(dim=1).values.mean()
            for w in warped
        ]
    ).mean()
    smoothness = torch.stack(
        [edge_aware_smoothness(d, target) / 2**s for s, d in enumerate(inv_depths)]
    ).mean()
    torch.testing.assert_close(terms.photometric, photometric)
    torch.testing.assert_close(terms.smoothness, smoothness)
    torch.testing.assert_close(terms.total, photometric + 0.1 * smoothness)


@pytest.mark.parametrize("min_over_sources", [True, False])
def test_multiscale_loss_average_reprojection_ablation(min_over_sources: bool) -> None:
    target = torch.rand(1, 3, 8, 8)
    warped = [torch.stack([target, torch.rand(1, 3, 8, 8)], dim=1)]
    terms = multiscale_loss(
        target,
        warped[0],
        warped,
        [torch.ones(1, 1, 8, 8)],
        ssim_weight=0.85,
        smoothness_weight=0.0,
        automask=False,
        min_over_sources=min_over_sources,
    )
    if min_over_sources:
        assert float(terms.photometric) < 1e-5  # the perfect source wins every pixel
    else:
        assert float(terms.photometric) > 0.05


def test_per_sample_source_averaging_under_the_minimum() -> None:
    # Sample 0 averages its sources (a re-targeted sample), sample 1 takes the per-pixel
    # minimum: each scores as the whole-batch mode would score it alone.
    target = torch.rand(2, 3, 8, 8)
    warped = [torch.stack([target, torch.rand(2, 3, 8, 8)], dim=1)]  # source 0 is perfect
    kwargs = {"ssim_weight": 0.85, "smoothness_weight": 0.0, "automask": False}

    def photometric(sample: int, **how: object) -> float:
        one = [warped[0][sample : sample + 1]]
        inv = [torch.ones(1, 1, 8, 8)]
        return float(
            multiscale_loss(
                target[sample : sample + 1], one[0], one, inv, **kwargs, **how
            ).photometric
        )

    mixed = multiscale_loss(
        target, warped[0], warped, [torch.ones(2, 1, 8, 8)],
        average_sources=torch.tensor([True, False]), **kwargs,
    )  # fmt: skip
    alone = 0.5 * (photometric(0, min_over_sources=False) + photometric(1))
    assert photometric(1) < 1e-5 < photometric(0, min_over_sources=False)
    torch.testing.assert_close(float(mixed.photometric), alone, rtol=1e-6, atol=0)


def test_sources_to_compare_keeps_averages_or_mixes_per_sample() -> None:
    errors = torch.rand(2, 3, 4, 5)  # (B, N, H, W)
    mean = errors.mean(dim=1, keepdim=True)
    kept = sources_to_compare(errors, min_over_sources=True, average_sources=None)
    assert kept is errors
    averaged = sources_to_compare(errors, min_over_sources=False, average_sources=None)
    torch.testing.assert_close(averaged, mean)  # (B, 1, H, W): one candidate per pixel
    # The ablation averages every sample, whatever the per-sample flags say.
    flags = torch.tensor([True, False])
    torch.testing.assert_close(
        sources_to_compare(errors, min_over_sources=False, average_sources=flags), mean
    )
    mixed = sources_to_compare(errors, min_over_sources=True, average_sources=flags)
    assert mixed.shape == errors.shape
    torch.testing.assert_close(mixed[0], mean[0].expand(3, 4, 5))
    torch.testing.assert_close(mixed[1], errors[1])


def test_averaged_sources_skip_the_pixels_a_source_does_not_see() -> None:
    # Oracle: per pixel, the mean of the errors of the sources whose warp is valid there, the
    # plain mean where none is; samples under the minimum are untouched.
    errors = torch.rand(2, 2, 4, 5)  # (B, N, H, W)
    valid = torch.ones(2, 2, 4, 5, dtype=torch.bool)
    valid[0, 1, :, :2] = False  # source 1 of sample 0 leaves its image on two columns
    valid[0, :, 3, 4] = False  # a pixel no source sees
    flags = torch.tensor([True, False])
    mixed = sources_to_compare(errors, min_over_sources=True, average_sources=flags, valid=valid)
    expected = errors[0].mean(dim=0)
    expected[:, :2] = errors[0, 0, :, :2]
    expected[3, 4] = errors[0, :, 3, 4].mean()
    torch.testing.assert_close(mixed[0], expected.expand(2, 4, 5))
    torch.testing.assert_close(mixed[1], errors[1])


def test_multiscale_loss_averages_only_the_sources_in_view() -> None:
    # A re-targeted sample whose far source is perfect where it sees the target and garbage
    # where it left the image: with its valid mask the averaged loss is the near source's
    # error there, without it the garbage is paid for.
    target = torch.rand(1, 3, 8, 8)
    near = target + 0.05 * torch.rand(1, 3, 8, 8)
    far = target.clone()
    far[..., :, :3] = torch.rand(1, 3, 8, 3)
    warped = [torch.stack([near, far], dim=1)]
    valid = torch.ones(1, 2, 8, 8, dtype=torch.bool)
    valid[:, 1, :, :3] = False
    kwargs = {"ssim_weight": 0.0, "smoothness_weight": 0.0, "automask": False,
              "average_sources": torch.tensor([True])}  # fmt: skip
    inv = [torch.ones(1, 1, 8, 8)]
    loss = functools.partial(multiscale_loss, target, warped[0], warped, inv, **kwargs)
    masked, plain = float(loss(valid=[valid]).photometric), float(loss().photometric)
    near_error = (near - target).abs().mean(dim=1)[0]  # (H, W)
    expected = torch.cat([near_error[:, :3], 0.5 * near_error[:, 3:]], dim=1).mean()
    torch.testing.assert_close(masked, float(expected), rtol=1e-5, atol=0)
    assert plain > masked + 0.05


def test_automask_in_multiscale_loss_uses_unwarped_sources() -> None:
    # A static sample whose warps are wrong: with auto-masking the identity terms win and the
    # loss is ~0; without it the bad warps are paid for.
    target = torch.rand(1, 3, 10, 12)
    sources = target.unsqueeze(1).repeat(1, 2, 1, 1, 1)
    warped = [torch.rand(1, 2, 3, 10, 12)]
    inv_depths = [torch.ones(1, 1, 10, 12)]
    kwargs = {
        "ssim_weight": 0.85,
        "smoothness_weight": 0.0,
        "generator": torch.Generator().manual_seed(0),
    }
    masked = multiscale_loss(target, sources, warped, inv_depths, automask=True, **kwargs)
    unmasked = multiscale_loss(target, sources, warped, inv_depths, automask=False, **kwargs)
    assert float(masked.photometric) < 1e-4 and float(masked.automask_fraction) < 0.05
    assert float(unmasked.photometric) > 0.1
    averaged = multiscale_loss(
        target, sources, warped, inv_depths, automask=True, min_over_sources=False, **kwargs
    )
    assert float(averaged.photometric) < 1e-4


def test_block_mean_matches_reflection_padded_average_pooling() -> None:
    # Oracle: torch's own reflection pad + 3x3 average pooling (the monodepth2 formulation).
    x = torch.rand(2, 3, 7, 9, dtype=torch.float64)
    reference = F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), 3, stride=1)
    torch.testing.assert_close(block_mean(x), reference, atol=1e-12, rtol=0)


def test_block_mean_adjoint_dot_product() -> None:
    # <A x, g> = <x, A^T g> for random x, g pins the adjoint used by the fused SSIM gradient.
    x = torch.rand(3, 2, 6, 11, dtype=torch.float64)
    g = torch.rand(3, 2, 6, 11, dtype=torch.float64)
    lhs = (block_mean(x) * g).sum()
    rhs = (x * block_mean_adjoint(g)).sum()
    torch.testing.assert_close(lhs, rhs, atol=1e-10, rtol=0)
    assert torch.autograd.gradcheck(block_mean, (x.clone().requires_grad_(),))


def test_fused_ssim_gradient_matches_autograd_through_the_formula() -> None:
    x = torch.rand(2, 2, 3, 6, 8, dtype=torch.float64, requires_grad=True)
    target = torch.rand(2, 1, 3, 6, 8, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: ssim_dissimilarity(x, target), (x,))
    weights = torch.rand(2, 2, 3, 6, 8, dtype=torch.float64)
    fused = ssim_dissimilarity(x, target)
    formula = ((1 - ssim(x, target)) / 2).clamp(0, 1)  # plain autograd path
    torch.testing.assert_close(fused, formula, atol=1e-12, rtol=0)
    (g_fused,) = torch.autograd.grad((fused * weights).sum(), x)
    (g_formula,) = torch.autograd.grad((formula * weights).sum(), x)
    torch.testing.assert_close(g_fused, g_formula, atol=1e-10, rtol=0)
    # With a differentiable target the plain path is taken and gradients reach it too.
    target_var = target.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda x, y: ssim_dissimilarity(x, y), (x, target_var))
