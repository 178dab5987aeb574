"""Transforms of whole samples, the images the loss compares included.

``mirror_samples`` flips every frame of a sample left-right and mirrors its intrinsics
(monodepth2's flip with p = 0.5). The mirrored sample is the view of a mirrored world, as valid
for self-supervision as the original, and the pose net then sees every turn also the other way
round, so it cannot learn a preference for one turn direction from one-sided training scenes
(right-hand traffic, street layouts).

``reverse_samples`` plays a sample backwards: the contexts at offsets -k and +k change places,
so the camera drives backwards through the same static scene, again a valid view for
self-supervision. Without it, every image the pose net sees as the first of a pair comes with
exactly one motion (to its successor), so the net can read the motion off that image alone
(where the road bends, how fast this street is driven) and never compare the two frames: our
pose nets did exactly that (docs/research-notes.md, "What each pressure did"). Reversed, the same
first image also comes with the reverse motion, and only the second frame tells which.

``retarget_to_first_frame`` keeps the time order and changes the stride instead: the sample's
earliest frame becomes the target, so its contexts lie one and two frames ahead, and the first
image of a pose pair then comes with a step of one frame in one pair and of two in the other.
Only the second frame tells which, as in the supervised probe that learned to measure the motion
once half its pairs were two frames apart (docs/research-notes.md, "Supervised probes").

``rotation_pairs`` makes pose-net pairs whose motion is known without any label: a frame and
the same frame seen by the camera turned by a random yaw. A pure rotation moves every pixel by
a homography, whatever the depth, so the second frame is exact (up to resampling) and the turn
between the two can only be found by comparing them.

``solo_tower_shares`` draws, per pose-net pair, whether one of the two-stream net's towers
answers alone (``Pressures.solo_tower_probability``).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from models.geometry import flip_intrinsics, invert_transform, pose_vec_to_transform, warp_image


def mirror_samples(
    rgb_tgt: torch.Tensor,
    rgb_ctx: torch.Tensor,
    K: torch.Tensor,
    probability: float,
    *,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Flip each sample left-right (all its frames, and its intrinsics) with ``probability``.

    Args:
        rgb_tgt: (B, 3, H, W) target frames.
        rgb_ctx: (B, N, 3, H, W) context frames.
        K: (B, 3, 3) intrinsics at this resolution; flipped ones get ``cx -> W - 1 - cx``.
        probability: per sample, in [0, 1].

    Returns:
        rgb_tgt, rgb_ctx and K with the drawn samples mirrored, and the (B,) bool draw.
    """
    B, W = rgb_tgt.shape[0], rgb_tgt.shape[-1]
    flip = torch.rand(B, generator=generator, device=rgb_tgt.device) < probability  # (B,)
    rgb_tgt = torch.where(flip[:, None, None, None], rgb_tgt.flip(-1), rgb_tgt)
    rgb_ctx = torch.where(flip[:, None, None, None, None], rgb_ctx.flip(-1), rgb_ctx)
    K = torch.where(flip[:, None, None], flip_intrinsics(K, W), K)
    return rgb_tgt, rgb_ctx, K, flip


def reversal_permutation(context_offsets: tuple[int, ...]) -> list[int]:
    """Context index of the opposite offset for each context: (-1, 1) -> [1, 0].

    Raises:
        ValueError: an offset whose opposite is not among the contexts (a sample cannot be
            reversed then).
    """
    offsets = list(context_offsets)
    missing = [o for o in offsets if -o not in offsets]
    if missing:
        raise ValueError(
            f"time reversal needs symmetric context offsets; {missing} in {offsets} have no "
            "opposite"
        )
    return [offsets.index(-o) for o in offsets]


def reverse_samples(
    rgb_ctx: torch.Tensor,
    context_offsets: tuple[int, ...],
    probability: float,
    *,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Play each sample backwards with ``probability``: swap its contexts at -k and +k.

    The target, and with it the depth the loss warps with, stays; only which context sits at
    which offset changes, so the pose net is asked for the reverse motions.

    Args:
        rgb_ctx: (B, N, 3, H, W) context frames in ``context_offsets`` order.
        context_offsets: (N,) offsets, each with its opposite among them.
        probability: per sample, in [0, 1].

    Returns:
        rgb_ctx with the drawn samples' contexts reordered, and the (B,) bool draw.
    """
    order = reversal_permutation(context_offsets)
    B = rgb_ctx.shape[0]
    flip = torch.rand(B, generator=generator, device=rgb_ctx.device) < probability  # (B,)
    reversed_ctx = rgb_ctx[:, order]
    return torch.where(flip[:, None, None, None, None], reversed_ctx, rgb_ctx), flip


def retargeted_offsets(context_offsets: tuple[int, ...]) -> tuple[int, list[int]]:
    """Index of the earliest context and the offsets after re-targeting onto it:
    (-1, 1) -> (0, [1, 2]); the earliest context's slot takes the old target.

    Raises:
        ValueError: no context lies before the target (nothing to re-target onto).
    """
    offsets = list(context_offsets)
    earliest = min(offsets)
    if earliest >= 0:
        raise ValueError(f"re-targeting needs a context before the target; offsets {offsets}")
    first = offsets.index(earliest)
    return first, [-earliest if i == first else o - earliest for i, o in enumerate(offsets)]


def retarget_to_first_frame(
    rgb_tgt: torch.Tensor,
    rgb_ctx: torch.Tensor,
    context_offsets: tuple[int, ...],
    probability: float,
    *,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Make each sample's earliest frame its target with ``probability``.

    ``(t-1, t, t+1)`` becomes target ``t-1`` with contexts ``t`` (offset +1) and ``t+1``
    (offset +2): the earliest context takes the old target's place in the context order, every
    other context keeps its place with its offset shifted. The loss then warps the contexts
    into the earliest frame with that frame's depth; nothing else about the sample changes.

    Args:
        rgb_tgt: (B, 3, H, W) target frames.
        rgb_ctx: (B, N, 3, H, W) context frames in ``context_offsets`` order.
        context_offsets: (N,) offsets of the contexts from the target, at least one negative.
        probability: per sample, in [0, 1].

    Returns:
        rgb_tgt, rgb_ctx, the (B, N) int64 per-sample context offsets, and the (B,) bool draw.

    Raises:
        ValueError: no context lies before the target (nothing to re-target onto).
    """
    first, moved_offsets = retargeted_offsets(context_offsets)
    B, device = rgb_tgt.shape[0], rgb_tgt.device
    draw = torch.rand(B, generator=generator, device=device) < probability  # (B,)
    moved_ctx = rgb_ctx.clone()
    moved_ctx[:, first] = rgb_tgt
    original = torch.tensor(context_offsets, dtype=torch.int64, device=device)
    moved = torch.tensor(moved_offsets, dtype=torch.int64, device=device)
    return (
        torch.where(draw[:, None, None, None], rgb_ctx[:, first], rgb_tgt),
        torch.where(draw[:, None, None, None, None], moved_ctx, rgb_ctx),
        torch.where(draw[:, None], moved, original),  # (B, N)
        draw,
    )


class RotationPairs(NamedTuple):
    """Frames and their copies seen by a camera turned by a random yaw (``rotation_pairs``)."""

    first: torch.Tensor  # (B, C, H, W) the frames, band filled
    second: torch.Tensor  # (B, C, H, W) the turned views, band filled
    T_second_first: torch.Tensor  # (B, 4, 4) the pure rotation
    band: torch.Tensor  # (B, 1, H, W) bool, pixels filled in both (outside some turned view)


def rotation_pairs(
    images: torch.Tensor,
    K: torch.Tensor,
    max_yaw: float,
    *,
    extra: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
) -> tuple[RotationPairs, torch.Tensor | None]:
    """Pair every frame with its view from the same camera turned by a yaw in [-max, max].

    The turned view samples the frame through the rotation's homography (``warp_image`` with
    any depth: a rotation has no parallax). Where it would look outside the frame, which
    side and how wide tells the turn without comparing anything, so the pixels that leave the
    frame for the largest turn either way are filled with 0.5 in both images, the same pixels
    whatever yaw was drawn.

    Args:
        images: (B, C, H, W) frames in [0, 1].
        K: (B, 3, 3) intrinsics at this resolution.
        max_yaw: radians, > 0.
        extra: (B, C', H, W) maps of the same frames to turn alike (the depth stream's
            disparities), band filled with each map's mean; or None.

    Returns:
        ``RotationPairs`` and the turned ``extra`` (first, second stacked on dim 1: (B, 2, C',
        H, W)) or None.
    """
    if not max_yaw > 0:
        raise ValueError(f"max_yaw must be > 0, got {max_yaw}")
    B, _, H, W = images.shape
    device, dtype = images.device, images.dtype
    yaw = (2 * torch.rand(B, generator=generator, device=device) - 1) * max_yaw  # (B,)

    def turn(angle: torch.Tensor) -> torch.Tensor:  # (B,) -> (B, 4, 4) T_second_first
        vec = torch.zeros(B, 6, device=device, dtype=dtype)
        vec[:, 4] = angle
        return pose_vec_to_transform(vec)

    ones = torch.ones(B, 1, H, W, device=device, dtype=dtype)
    band = torch.zeros(B, 1, H, W, dtype=torch.bool, device=device)
    for sign in (-1.0, 1.0):
        widest = torch.full((B,), sign * max_yaw, device=device, dtype=dtype)
        _, valid = warp_image(ones, ones, invert_transform(turn(widest)), K)
        band |= ~valid
    T_second_first = turn(yaw)

    def turned(x: torch.Tensor) -> torch.Tensor:
        return warp_image(x, ones, invert_transform(T_second_first), K)[0]

    pairs = RotationPairs(
        images.masked_fill(band, 0.5), turned(images).masked_fill(band, 0.5), T_second_first, band
    )
    if extra is None:
        return pairs, None
    fill = extra.mean(dim=(2, 3), keepdim=True).expand_as(extra)
    return pairs, torch.stack(
        [torch.where(band, fill, extra), torch.where(band, fill, turned(extra))], dim=1
    )


def solo_tower_shares(
    batch: int, probability: float, generator: torch.Generator | None, device: torch.device
) -> torch.Tensor:
    """(B,) the RGB tower's share of each pair's answer (``PoseNet.forward``'s ``rgb_share``):
    with ``probability`` one tower answers alone, the RGB (1) or the depth tower (0) with equal
    chance; otherwise the two are averaged (0.5)."""
    solo = torch.rand(batch, generator=generator, device=device) < probability
    rgb = torch.rand(batch, generator=generator, device=device) < 0.5
    alone = torch.where(rgb, 1.0, 0.0)
    return torch.where(solo, alone, torch.full_like(alone, 0.5))
