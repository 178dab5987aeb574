"""The self-supervised objective (paper section 3.3, appendix C; docs/method.md a.5).

- ``ssim``: SSIM with a 3x3 block filter (average pooling, stride 1) on reflection-padded
  images, C1 = 0.01^2, C2 = 0.03^2.
- ``photometric_error``: ``alpha * (1 - SSIM) / 2 + (1 - alpha) * |a - b|``, averaged over
  channels, per pixel.
- ``min_reprojection``: auto-masking (Godard et al. 2019) by stacking the identity errors of
  the unwarped sources next to the warped errors and taking the per-pixel minimum; a pixel
  whose minimum is an identity error is static or textureless and contributes that constant.
- ``edge_aware_smoothness``: first-order gradients of mean-normalised inverse depth, weighted
  by ``exp(-|image gradient|)``.
- ``multiscale_loss``: every scale's inverse depth is already at the input resolution (paper:
  "we upsample the depth maps across all the scales to the resolution of the input image");
  ``L = (1/S) sum_s [L_photo,s + lambda * L_smooth,s / 2^s]``.

All images are in [0, 1]. Every function is pure and returns tensors; the composition returns
each term separately for logging.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2

# Ties between identity and warped errors (static frames, flat regions) are broken by this
# much Gaussian noise on the identity errors (monodepth2, vidar's jitter_identity_reprojection).
IDENTITY_TIE_BREAK_STD = 1e-5


class BlockStats(NamedTuple):
    """SSIM's local statistics: 3x3 block mean and variance of the reflection-padded image."""

    mean: torch.Tensor
    var: torch.Tensor


def _box3(x: torch.Tensor, dim: int, *, adjoint: bool = False) -> torch.Tensor:
    """3-tap box sum along ``dim`` with reflection at the borders, or its adjoint.

    Forward: ``out[i] = x[i-1] + x[i] + x[i+1]`` with the reflected ``x[-1] = x[1]`` and
    ``x[n] = x[n-2]``, i.e. ``out[0] = x[0] + 2 x[1]``. The adjoint sums with zero padding
    and adds ``x[0]`` to ``out[1]`` and ``x[n-1]`` to ``out[n-2]`` (the reflected taps).
    Written with slices because it is several times faster on CPU than reflection padding
    followed by ``avg_pool2d`` (BENCHMARKS.md, model section).
    """
    n = x.shape[dim]
    out = torch.empty_like(x)
    inner = out.narrow(dim, 1, n - 2)
    torch.add(x.narrow(dim, 0, n - 2), x.narrow(dim, 1, n - 2), out=inner)
    inner += x.narrow(dim, 2, n - 2)
    first, last = x.narrow(dim, 0, 1), x.narrow(dim, n - 1, 1)
    second, second_last = x.narrow(dim, 1, 1), x.narrow(dim, n - 2, 1)
    if adjoint:
        out.narrow(dim, 0, 1).copy_(first + second)
        out.narrow(dim, n - 1, 1).copy_(last + second_last)
        out.narrow(dim, 1, 1).add_(first)
        out.narrow(dim, n - 2, 1).add_(last)
    else:
        out.narrow(dim, 0, 1).copy_(first + 2 * second)
        out.narrow(dim, n - 1, 1).copy_(last + 2 * second_last)
    return out


class _BlockMean(torch.autograd.Function):
    """``block_mean`` as an autograd function whose backward is the exact adjoint."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        return _box3(_box3(x, -2), -1).div_(9.0)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return block_mean_adjoint(grad)


def block_mean(x: torch.Tensor) -> torch.Tensor:
    """3x3 mean (stride 1) of the reflection-padded image; (..., C, H, W) with H, W >= 3."""
    return _BlockMean.apply(x)


def block_stats(image: torch.Tensor) -> BlockStats:
    """Block mean and variance of (..., C, H, W) images."""
    mean = block_mean(image)
    return BlockStats(mean, block_mean(image * image) - mean * mean)


def block_mean_adjoint(grad: torch.Tensor) -> torch.Tensor:
    """Adjoint of ``block_mean``: ``<block_mean(x), g> == <x, block_mean_adjoint(g)>``."""
    return _box3(_box3(grad, -2, adjoint=True), -1, adjoint=True).div_(9.0)


def _ssim_parts(x: torch.Tensor, y: torch.Tensor, y_stats: BlockStats) -> tuple[torch.Tensor, ...]:
    """SSIM, its factors ``S = (n1 n2) / (d1 d2)`` and ``mu_x``, for (..., C, H, W) inputs."""
    x_stats = block_stats(x)
    mu_xy = x_stats.mean * y_stats.mean
    n1 = 2 * mu_xy + SSIM_C1
    n2 = 2 * (block_mean(x * y) - mu_xy) + SSIM_C2
    d1 = x_stats.mean * x_stats.mean + y_stats.mean * y_stats.mean + SSIM_C1
    d2 = x_stats.var + y_stats.var + SSIM_C2
    return n1 * n2 / (d1 * d2), n1, n2, d1, d2, x_stats.mean


def ssim(x: torch.Tensor, y: torch.Tensor, *, y_stats: BlockStats | None = None) -> torch.Tensor:
    """Per-pixel SSIM with 3x3 block statistics (differentiable in both inputs).

    Args:
        x: (..., C, H, W) images in [0, 1].
        y: images broadcastable to ``x`` (e.g. one target (B, 1, C, H, W) for N sources).
        y_stats: ``block_stats(y)``, when the caller reuses them across calls.

    Returns:
        SSIM map in [-1, 1], shaped like ``x``.
    """
    return _ssim_parts(x, y, y_stats if y_stats is not None else block_stats(y))[0]


class _SSIMDissimilarity(torch.autograd.Function):
    """``clamp((1 - SSIM(x, y)) / 2, 0, 1)`` with an analytic gradient for x only.

    The photometric loss differentiates SSIM only with respect to the warped image; the
    target is data. Autograd through the formula keeps a dozen full-size intermediates and
    runs ~40 element-wise backward kernels per call; the closed form below needs three adjoint
    block means. With S = n1 n2 / (d1 d2) (see ``_ssim_parts``):
    dS/dmu_x = 2 S [mu_y (1/n1 - 1/n2) - mu_x (1/d1 - 1/d2)], dS/dE[x^2] = -S / d2,
    dS/dE[xy] = 2 S / n2, and dL/dx = A^T(g dS/dmu_x) + 2x A^T(g dS/dE[x^2])
    + y A^T(g dS/dE[xy]) with A the block mean.
    """

    @staticmethod
    def forward(
        ctx, x: torch.Tensor, y: torch.Tensor, y_mean: torch.Tensor, y_var: torch.Tensor
    ) -> torch.Tensor:
        y_stats = BlockStats(y_mean, y_var)
        S, n1, n2, d1, d2, mu_x = _ssim_parts(x, y, y_stats)
        ctx.save_for_backward(x, y, y_mean, mu_x, S, n1, n2, d1, d2)
        return ((1.0 - S) / 2.0).clamp_(0.0, 1.0)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        x, y, y_mean, mu_x, S, n1, n2, d1, d2 = ctx.saved_tensors
        # Element-wise passes dominate on CPU, so intermediates are reused in place.
        # d clamp((1 - S) / 2) / dS: -1/2 inside the clamp range, 0 where it saturates.
        gS = torch.where((S > -1.0) & (S < 1.0), grad, torch.zeros_like(grad)).mul_(S)
        gS.mul_(-0.5)
        inv_n2, inv_d2 = n2.reciprocal(), d2.reciprocal()
        d_mu = (n1.reciprocal().sub_(inv_n2)).mul_(y_mean)
        d_mu.sub_(d1.reciprocal().sub_(inv_d2).mul_(mu_x)).mul_(gS).mul_(2.0)
        d_exx = inv_d2.mul_(gS).neg_()
        d_exy = inv_n2.mul_(gS).mul_(2.0)
        grad_x = block_mean_adjoint(d_mu)
        grad_x.add_(block_mean_adjoint(d_exx).mul_(x).mul_(2.0))
        grad_x.add_(block_mean_adjoint(d_exy).mul_(y))
        return grad_x, None, None, None


def ssim_dissimilarity(
    x: torch.Tensor, y: torch.Tensor, *, y_stats: BlockStats | None = None
) -> torch.Tensor:
    """``clamp((1 - SSIM) / 2, 0, 1)``, shaped like ``x``.

    Uses the closed-form gradient when only ``x`` needs one (the photometric loss), plain
    autograd otherwise.
    """
    if y_stats is None:
        y_stats = block_stats(y)
    if y.requires_grad or y_stats.mean.requires_grad or y_stats.var.requires_grad:
        return ((1.0 - ssim(x, y, y_stats=y_stats)) / 2.0).clamp(0.0, 1.0)
    return _SSIMDissimilarity.apply(
        x, y.expand_as(x), y_stats.mean.expand_as(x), y_stats.var.expand_as(x)
    )


def photometric_error(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    ssim_weight: float,
    target_stats: BlockStats | None = None,
) -> torch.Tensor:
    """Paper eq. 1: ``alpha (1 - SSIM)/2 + (1 - alpha) L1``, averaged over channels.

    Args:
        pred: (..., C, H, W) images in [0, 1].
        target: images broadcastable to ``pred``.
        ssim_weight: alpha (0.85 in the paper).
        target_stats: ``block_stats(target)`` to reuse.

    Returns:
        (..., 1, H, W) per-pixel error.
    """
    l1 = (pred - target).abs().mean(dim=-3, keepdim=True)
    if ssim_weight == 0.0:
        return l1
    dssim = ssim_dissimilarity(pred, target, y_stats=target_stats).mean(dim=-3, keepdim=True)
    return ssim_weight * dssim + (1.0 - ssim_weight) * l1


def per_source_photometric_errors(
    sources: torch.Tensor,
    target: torch.Tensor,
    *,
    ssim_weight: float,
    target_stats: BlockStats | None = None,
) -> torch.Tensor:
    """Photometric error of each of N images against one target.

    Used for the warped sources and, with the unwarped sources, for the auto-mask's identity
    errors. The target broadcasts over the N sources, so its SSIM statistics are computed
    once (or passed in).

    Args:
        sources: (B, N, 3, H, W) images in [0, 1].
        target: (B, 3, H, W).
        target_stats: ``block_stats(target)`` to reuse.

    Returns:
        (B, N, H, W).
    """
    if target_stats is not None:
        target_stats = BlockStats(*(t.unsqueeze(1) for t in target_stats))
    errors = photometric_error(
        sources, target.unsqueeze(1), ssim_weight=ssim_weight, target_stats=target_stats
    )  # (B, N, 1, H, W)
    return errors.squeeze(2)


class Reprojection(NamedTuple):
    """Per-pixel photometric loss after auto-masking and the minimum over sources."""

    loss_map: torch.Tensor  # (B, 1, H, W)
    automask: torch.Tensor  # (B, 1, H, W) bool: True where a warped source won the minimum
    source_index: torch.Tensor  # (B, 1, H, W) long: which source (0..N-1) gave the minimum


def min_reprojection(
    warped_errors: torch.Tensor,
    identity_errors: torch.Tensor | None,
    *,
    tie_break_std: float = IDENTITY_TIE_BREAK_STD,
    generator: torch.Generator | None = None,
) -> Reprojection:
    """Auto-mask and per-pixel minimum over sources (paper eqs. 2-3, monodepth2).

    Args:
        warped_errors: (B, N, H, W) errors of the N warped sources against the target.
        identity_errors: (B, N, H, W) errors of the unwarped sources, or None to disable
            auto-masking.
        tie_break_std: std of the Gaussian noise added to identity errors only.
        generator: RNG for that noise (reproducibility).

    Returns:
        ``Reprojection`` with the (B, 1, H, W) minimum and the auto-mask.
    """
    N = warped_errors.shape[1]
    if identity_errors is None:
        loss_map, index = warped_errors.min(dim=1, keepdim=True)
        return Reprojection(loss_map, torch.ones_like(index, dtype=torch.bool), index)
    noise = torch.randn(
        identity_errors.shape,
        generator=generator,
        device=identity_errors.device,
        dtype=identity_errors.dtype,
    )
    identity_errors = identity_errors + tie_break_std * noise
    stacked = torch.cat([identity_errors, warped_errors], dim=1)  # (B, 2N, H, W)
    loss_map, index = stacked.min(dim=1, keepdim=True)
    return Reprojection(loss_map, index >= N, index % N)


def edge_aware_smoothness(inv_depth: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware first-order smoothness of mean-normalised inverse depth (paper eq. 4).

    Dividing by the per-image mean makes the term independent of the monocular scale, so it
    cannot be lowered by shrinking the depth (monodepth2).

    Args:
        inv_depth: (B, 1, H, W) inverse depth (or disparity).
        image: (B, 3, H, W) image in [0, 1] at the same resolution.

    Returns:
        Scalar: ``mean|dx d*| exp(-|dx I|) + mean|dy d*| exp(-|dy I|)``.
    """
    d = inv_depth / (inv_depth.mean(dim=(2, 3), keepdim=True) + 1e-7)
    grad_d_x = (d[..., :, :-1] - d[..., :, 1:]).abs()
    grad_d_y = (d[..., :-1, :] - d[..., 1:, :]).abs()
    grad_i_x = (image[..., :, :-1] - image[..., :, 1:]).abs().mean(dim=1, keepdim=True)
    grad_i_y = (image[..., :-1, :] - image[..., 1:, :]).abs().mean(dim=1, keepdim=True)
    return (grad_d_x * torch.exp(-grad_i_x)).mean() + (grad_d_y * torch.exp(-grad_i_y)).mean()


def average_where(
    errors: torch.Tensor, samples: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """(B, N, H, W) per-source errors with the (B,) bool ``samples`` replaced by their mean
    over the N sources in every source's place, so that the minimum over sources (and the
    auto-mask's competition of warped against identity errors) sees only the average there.

    ``valid``: (B, N, H, W) bool, where each source's warp lands inside its image, or None.
    With it the mean runs over the sources that see the pixel: a source whose warp left the
    image samples its border there (``warp_image``'s padding), an error that says nothing of
    the motion, and under the plain mean it would be paid for on every out-of-view pixel
    (about 29 % of a target's pixels for a source one frame ahead, 43 % two frames ahead).
    A pixel no source sees keeps the plain mean."""
    mean = errors.mean(dim=1, keepdim=True)  # (B, 1, H, W)
    if valid is not None:
        weights = valid.to(errors.dtype)
        seen = weights.sum(dim=1, keepdim=True)
        in_view = (errors * weights).sum(dim=1, keepdim=True) / seen.clamp(min=1)
        mean = torch.where(seen > 0, in_view, mean)
    return torch.where(samples[:, None, None, None], mean.expand_as(errors), errors)


def sources_to_compare(
    errors: torch.Tensor,
    *,
    min_over_sources: bool,
    average_sources: torch.Tensor | None,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """The (B, N', H, W) errors the per-pixel minimum runs over, from (B, N, H, W) per-source
    errors: all N (paper eq. 3); their mean alone, N' = 1 (``min_over_sources`` off,
    monodepth2's avg_reprojection ablation, which averages out-of-view pixels too); or the
    mean over the sources that see the pixel (``valid``, (B, N, H, W) bool or None) in the
    place of every source for the (B,) bool ``average_sources`` samples (``average_where``).
    Warped and identity errors go through the same rule, so the auto-mask compares like with
    like (an unwarped source sees every pixel: its ``valid`` is None)."""
    if not min_over_sources:
        return errors.mean(dim=1, keepdim=True)
    if average_sources is not None:
        return average_where(errors, average_sources, valid)
    return errors


class LossTerms(NamedTuple):
    """The objective and its parts, each a scalar tensor (for logging)."""

    total: torch.Tensor
    photometric: torch.Tensor  # mean over scales of the auto-masked min-reprojection loss
    smoothness: torch.Tensor  # mean over scales of smoothness / 2^s, before lambda
    automask_fraction: torch.Tensor  # share of pixels where a warped source won (scale 0)
    # static-pair term before its weight (models.sfm: SfMModel static_pair_weight), or None
    static_pair: torch.Tensor | None = None
    # rotation-pair term before its weight (SfMModel rotation_pair_weight), or None
    rotation_pair: torch.Tensor | None = None
    # composition term before its weight (SfMModel composition_weight), or None
    composition: torch.Tensor | None = None
    # static-view term before its weight (SfMModel static_view_weight), or None
    static_view: torch.Tensor | None = None
    # per-tower photometric term before its weight (SfMModel tower_photometric_weight), or None
    tower_photometric: torch.Tensor | None = None


def multiscale_loss(
    target: torch.Tensor,
    sources: torch.Tensor,
    warped: list[torch.Tensor],
    inv_depths: list[torch.Tensor],
    *,
    ssim_weight: float,
    smoothness_weight: float,
    automask: bool = True,
    min_over_sources: bool = True,
    average_sources: torch.Tensor | None = None,
    valid: list[torch.Tensor] | None = None,
    generator: torch.Generator | None = None,
) -> LossTerms:
    """Combine photometric and smoothness terms over all scales at full resolution.

    Args:
        target: (B, 3, H, W) un-augmented target image in [0, 1].
        sources: (B, N, 3, H, W) the un-augmented, unwarped sources (auto-mask identity terms).
        warped: one (B, N, 3, H, W) tensor per scale: the N sources warped into the target
            with that scale's (upsampled) depth.
        inv_depths: one (B, 1, H, W) inverse depth per scale, at the input resolution.
        ssim_weight: alpha in eq. 1.
        smoothness_weight: lambda in eq. 5.
        automask: compete against the identity errors of the unwarped sources (eq. 2).
        min_over_sources: per-pixel minimum over sources (paper eq. 3) or their average.
        average_sources: (B,) bool, samples that average their sources even under
            ``min_over_sources`` (``models.sample_transforms.retarget_to_first_frame``), or None.
        valid: one (B, N, H, W) bool per scale, where each warped source projects inside its
            image (``warp_image``); the averaged samples average over those (``average_where``).
            None: every source counts everywhere.
        generator: RNG of the auto-mask tie-break.

    Returns:
        ``LossTerms``.
    """
    # The target's SSIM statistics are shared by every source at every scale.
    target_stats = block_stats(target) if ssim_weight != 0.0 else None
    compare = functools.partial(
        sources_to_compare, min_over_sources=min_over_sources, average_sources=average_sources
    )
    identity_errors = (
        compare(
            per_source_photometric_errors(
                sources, target, ssim_weight=ssim_weight, target_stats=target_stats
            )
        )
        if automask
        else None
    )  # (B, N', H, W)
    photometric_terms, smoothness_terms = [], []
    automask_fraction = target.new_ones(())
    valid_per_scale = valid if valid is not None else [None] * len(warped)
    for scale, (warped_s, inv_depth_s, valid_s) in enumerate(
        zip(warped, inv_depths, valid_per_scale, strict=True)
    ):
        errors = compare(
            per_source_photometric_errors(
                warped_s, target, ssim_weight=ssim_weight, target_stats=target_stats
            ),
            valid=valid_s,
        )  # (B, N', H, W)
        reprojection = min_reprojection(errors, identity_errors, generator=generator)
        photometric_terms.append(reprojection.loss_map.mean())
        if scale == 0:
            automask_fraction = reprojection.automask.float().mean()
        smoothness_terms.append(edge_aware_smoothness(inv_depth_s, target) / 2**scale)
    photometric = torch.stack(photometric_terms).mean()
    smoothness = torch.stack(smoothness_terms).mean()
    total = photometric + smoothness_weight * smoothness
    return LossTerms(total, photometric, smoothness, automask_fraction)
