"""Augmentations of the networks' inputs (never of the images the loss compares).

- Sparsity-inducing noise patches (paper section 3.4, docs/method.md a.6): random square patches of
  uniform noise covering a random 20-40 % of the image, sides 80-100 px at 320x320, applied to
  the pose net's RGB and depth inputs only. Decisions on the open details:
  - The side range is given for a reference resolution and scaled by
    ``sqrt(H * W) / reference_size``, so a patch covers the same share of any image.
  - Patches are added one at a time until the union reaches the drawn coverage; a patch that
    would push the union past the top of the coverage range is not added (the mask stops there
    once it covers the bottom of the range), so every mask's coverage lies inside the range.
  - One mask per frame, shared by that frame's RGB and depth inputs (the same pixels are
    unreliable in both modalities), independent across samples. Across the two frames of a
    pose-net pair, ``pair_patches`` decides: ``"independent"`` draws each frame's mask and
    noise on its own (a pixel is then hidden in at least one frame of the pair for ~1.7x the
    drawn coverage: 36-64 % for 20-40 %, and a hidden region differs between the frames as
    much as any region can, which reads as violent motion); ``"same_pixels"`` draws one mask
    for both frames (the hidden share is the drawn coverage) with noise drawn per frame;
    ``"same_noise"`` puts the very same patches on both frames, like dirt on the lens: a
    hidden region then shows no motion at all.
  - Fill: i.i.d. uniform noise over the input's valid range: [0, 1] for RGB (before the
    networks' normalisation), each depth map's own [min, max] for the depth stream, which works
    for any depth representation.
- Colour jitter (monodepth2 ranges): brightness, contrast, saturation factors and a hue
  rotation, one draw per sample shared by all its frames, applied with a probability.

Whole-sample transforms, loss images included (mirror, time reversal, re-targeting, rotation
pairs), are in ``models.sample_transforms``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

# The patch loop stops after this many draws even if a mask has not reached its coverage.
# With the paper's ranges a mask needs ~4-10 patches; the cap only guards against
# configurations that cannot be satisfied (pipeline.config.validate rejects the obvious ones).
MAX_PATCH_DRAWS = 400

# ITU-R BT.601 luma weights, used for saturation and contrast.
LUMA_WEIGHTS = (0.299, 0.587, 0.114)


class NoisePatchSpec(NamedTuple):
    """Parameters of the sparsity-inducing augmentation."""

    coverage: tuple[float, float]  # share of the image covered by the union of patches
    side_px: tuple[int, int]  # patch side range at the reference resolution, in pixels
    reference_size: int  # the resolution the side range is given for (paper: 320)
    probability: float  # chance that a frame (a pair, unless independent) gets patches at all
    pair_patches: str = "independent"  # or "same_pixels", "same_noise" (see the module doc)


def patch_side_range(spec: NoisePatchSpec, height: int, width: int) -> tuple[int, int]:
    """Side range in pixels for an image of this size (``side_px`` scaled by area)."""
    scale = math.sqrt(height * width) / spec.reference_size
    low = max(1, round(spec.side_px[0] * scale))
    high = max(low, round(spec.side_px[1] * scale))
    return min(low, height, width), min(high, height, width)


def draw_squares(
    num: int,
    height: int,
    width: int,
    side_range: tuple[int, int],
    *,
    device: torch.device | None = None,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Draw one square per mask: side ~ U{low..high}, placed uniformly inside the image.

    Returns:
        top, left, side: each (num,) long.
    """
    side = torch.randint(
        side_range[0], side_range[1] + 1, (num,), generator=generator, device=device
    )
    top = (torch.rand(num, generator=generator, device=device) * (height - side + 1)).long()
    left = (torch.rand(num, generator=generator, device=device) * (width - side + 1)).long()
    return top, left, side


def sample_patch_masks(
    num_masks: int,
    height: int,
    width: int,
    spec: NoisePatchSpec,
    *,
    device: torch.device | None = None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Draw union-of-squares masks, vectorised over masks.

    Each mask draws a coverage target ``c ~ U(coverage)`` and adds squares until the union
    covers ``c``. A square that would push the union past ``coverage[1]`` is rejected; a mask
    that already covers ``coverage[0]`` stops at such a square instead of redrawing, so the
    loop ends after a handful of draws and every coverage lies inside the range.

    Returns:
        (num_masks, 1, H, W) bool, True where noise replaces the input.
    """
    total = height * width
    low, high = spec.coverage
    target = low + (high - low) * torch.rand(num_masks, generator=generator, device=device)
    target = target * total  # (M,) pixels
    side_range = patch_side_range(spec, height, width)
    rows = torch.arange(height, device=device).view(1, height, 1)
    cols = torch.arange(width, device=device).view(1, 1, width)
    masks = torch.zeros(num_masks, height, width, dtype=torch.bool, device=device)
    covered = torch.zeros(num_masks, device=device)
    wanting = torch.rand(num_masks, generator=generator, device=device) < spec.probability
    for _ in range(MAX_PATCH_DRAWS):
        if not bool(wanting.any()):
            break
        top, left, side = (
            x.view(-1, 1, 1)
            for x in draw_squares(
                num_masks, height, width, side_range, device=device, generator=generator
            )
        )
        patch = (rows >= top) & (rows < top + side) & (cols >= left) & (cols < left + side)
        candidate = masks | patch  # (M, H, W)
        candidate_covered = candidate.sum(dim=(1, 2)).float()
        fits = candidate_covered <= high * total
        accept = wanting & fits
        masks = torch.where(accept.view(-1, 1, 1), candidate, masks)
        covered = torch.where(accept, candidate_covered, covered)
        wanting = wanting & (covered < target) & (fits | (covered < low * total))
    return masks.unsqueeze(1)


def unit_noise_like(x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """U[0, 1] draws of ``x``'s shape, device and dtype (the fill before scaling)."""
    return torch.rand(x.shape, generator=generator, device=x.device, dtype=x.dtype)


def fill_with_noise(
    x: torch.Tensor,
    mask: torch.Tensor,
    low: torch.Tensor | float,
    high: torch.Tensor | float,
    *,
    generator: torch.Generator | None = None,
    unit_noise: torch.Tensor | None = None,
) -> torch.Tensor:
    """Replace masked pixels of ``x`` (B, C, H, W) with uniform noise in ``[low, high]``.

    ``mask`` is (B, 1, H, W) bool; ``low``/``high`` are floats or (B, 1, 1, 1) tensors.
    ``unit_noise`` (x's shape, in [0, 1]): the draw to use instead of a new one.
    """
    noise = unit_noise if unit_noise is not None else unit_noise_like(x, generator)
    noise = low + (high - low) * noise
    return torch.where(mask, noise, x)


def apply_noise_patches(
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    spec: NoisePatchSpec,
    *,
    generator: torch.Generator | None = None,
    mask: torch.Tensor | None = None,
    unit_noise: tuple[torch.Tensor, torch.Tensor | None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Obfuscate one frame per sample with noise patches, the same mask on RGB and depth.

    Args:
        rgb: (B, 3, H, W) pose-net RGB input in [0, 1].
        depth: (B, 1, H, W) depth-stream input, or None for the RGB-only pose net.
        spec: augmentation parameters.
        mask: (B, 1, H, W) bool to use instead of drawing one (a pair's shared mask).
        unit_noise: U[0, 1] draws shaped like ``rgb`` and ``depth`` to fill with instead of
            new ones (a pair's shared noise; scaled to each frame's own depth range).

    Returns:
        The augmented rgb (B, 3, H, W), depth (B, 1, H, W) or None, and the mask
        (B, 1, H, W) bool.
    """
    B, _, H, W = rgb.shape
    if mask is None:
        mask = sample_patch_masks(B, H, W, spec, device=rgb.device, generator=generator)
    rgb_unit, depth_unit = unit_noise if unit_noise is not None else (None, None)
    rgb = fill_with_noise(rgb, mask, 0.0, 1.0, generator=generator, unit_noise=rgb_unit)
    if depth is not None:
        low = depth.amin(dim=(1, 2, 3), keepdim=True)
        high = depth.amax(dim=(1, 2, 3), keepdim=True)
        depth = fill_with_noise(depth, mask, low, high, generator=generator, unit_noise=depth_unit)
    return rgb, depth, mask


Frame = tuple[torch.Tensor, torch.Tensor | None]  # (B, 3, H, W) RGB, (B, 1, H, W) depth or None
PAIR_PATCHES = ("independent", "same_pixels", "same_noise")


def apply_noise_patches_to_pair(
    first: Frame, second: Frame, spec: NoisePatchSpec, *, generator: torch.Generator | None = None
) -> tuple[Frame, Frame]:
    """Noise patches on both frames of a pose-net pair, as ``spec.pair_patches`` says.

    Each frame's RGB and depth share its mask. (The first frame is drawn completely before
    the second, so ``"independent"`` consumes the random stream as two
    ``apply_noise_patches`` calls do.)
    """
    if spec.pair_patches not in PAIR_PATCHES:
        raise ValueError(f"pair_patches must be one of {PAIR_PATCHES}, not {spec.pair_patches!r}")
    if spec.pair_patches == "same_noise":
        # The unit draws in the order apply_noise_patches makes them: mask, RGB, depth.
        rgb, depth = first
        B, _, H, W = rgb.shape
        mask = sample_patch_masks(B, H, W, spec, device=rgb.device, generator=generator)
        unit = (
            unit_noise_like(rgb, generator),
            None if depth is None else unit_noise_like(depth, generator),
        )
        frames = [
            apply_noise_patches(*f, spec, mask=mask, unit_noise=unit) for f in (first, second)
        ]
        return frames[0][:2], frames[1][:2]
    rgb_a, depth_a, mask = apply_noise_patches(*first, spec, generator=generator)
    shared = mask if spec.pair_patches == "same_pixels" else None
    rgb_b, depth_b, _ = apply_noise_patches(*second, spec, generator=generator, mask=shared)
    return (rgb_a, depth_a), (rgb_b, depth_b)


class ColorJitterSpec(NamedTuple):
    """Colour jitter ranges: factors are drawn from ``[1 - x, 1 + x]``, hue from ``[-h, h]``."""

    brightness: float
    contrast: float
    saturation: float
    hue: float  # fraction of a full turn of the hue circle
    probability: float


def _grayscale(images: torch.Tensor) -> torch.Tensor:
    """(..., 3, H, W) -> (..., 1, H, W) luma."""
    r, g, b = images.unbind(dim=-3)
    wr, wg, wb = LUMA_WEIGHTS
    return (wr * r + wg * g + wb * b).unsqueeze(-3)


def _rotate_hue(images: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate chroma in YIQ space by ``angle`` radians (B,), for (B, N, 3, H, W) images.

    A rotation of the I/Q plane is a linear, cheap stand-in for an HSV hue shift.
    """
    rgb_to_yiq = images.new_tensor(
        [[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]]
    )
    yiq_to_rgb = torch.linalg.inv(rgb_to_yiq)
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    rotation = torch.stack([one, zero, zero, zero, c, -s, zero, s, c], -1).view(-1, 3, 3)
    transform = yiq_to_rgb @ rotation @ rgb_to_yiq  # (B, 3, 3)
    return torch.einsum("bij,bnjhw->bnihw", transform, images)


def color_jitter(
    images: torch.Tensor, spec: ColorJitterSpec, *, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Jitter all frames of each sample with one shared draw.

    Args:
        images: (B, N, 3, H, W) frames in [0, 1].

    Returns:
        (B, N, 3, H, W) jittered frames in [0, 1].
    """
    B = images.shape[0]

    def factor(amount: float) -> torch.Tensor:  # (B, 1, 1, 1, 1)
        u = torch.rand(B, generator=generator, device=images.device, dtype=images.dtype)
        return (1.0 - amount + 2.0 * amount * u).view(B, 1, 1, 1, 1)

    out = images * factor(spec.brightness)
    mean_luma = _grayscale(out).mean(dim=(1, 2, 3, 4), keepdim=True)
    out = mean_luma + factor(spec.contrast) * (out - mean_luma)
    luma = _grayscale(out)
    out = luma + factor(spec.saturation) * (out - luma)
    u = torch.rand(B, generator=generator, device=images.device, dtype=images.dtype)
    out = _rotate_hue(out, (2.0 * u - 1.0) * spec.hue * 2.0 * math.pi)
    out = out.clamp(0.0, 1.0)
    apply = torch.rand(B, generator=generator, device=images.device) < spec.probability
    return torch.where(apply.view(B, 1, 1, 1, 1), out, images)
