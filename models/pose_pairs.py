"""How a sample's target and contexts become temporally ordered pose-net pairs.

The pose net always sees a pair in time order. For a context after the target the pair is
(target, context) and its pose is ``T_ctx_tgt`` directly; for one before it, (context, target),
whose pose ``T_tgt_ctx`` is inverted. The order is decided per sample, since a re-targeted
training sample (``models.sample_transforms.retarget_to_first_frame``) has both contexts ahead.
"""

from __future__ import annotations

import torch

from models.geometry import invert_transform


def per_sample(
    condition: torch.Tensor, if_true: torch.Tensor, if_false: torch.Tensor
) -> torch.Tensor:
    """``if_true`` where the (B,) bool ``condition`` holds, else ``if_false`` (both (B, ...))."""
    return torch.where(condition.view(-1, *[1] * (if_true.dim() - 1)), if_true, if_false)


def ordered_pairs(
    net_tgt: torch.Tensor,
    net_ctx: torch.Tensor,
    disp_tgt: torch.Tensor,
    ctx_disps: list[torch.Tensor | None],
    offsets: torch.Tensor,
) -> list[tuple[torch.Tensor, tuple[torch.Tensor, ...]]]:
    """For each context, (``after`` (B,) bool, the temporally ordered pose pair (first RGB,
    second RGB, first disparity, second disparity)): (target, context) for a context after
    the target, (context, target) before it (``offsets`` (B, N)); disparities None when
    ``ctx_disps`` holds None (RGB-only)."""
    pairs = []
    for index, ctx_disp in enumerate(ctx_disps):
        after = offsets[:, index] > 0
        ctx_rgb = net_ctx[:, index]
        pair = [per_sample(after, net_tgt, ctx_rgb), per_sample(after, ctx_rgb, net_tgt)]
        if ctx_disp is None:
            pair += [None, None]
        else:
            pair += [per_sample(after, disp_tgt, ctx_disp), per_sample(after, ctx_disp, disp_tgt)]
        pairs.append((after, tuple(pair)))
    return pairs


def ctx_from_ordered(after: torch.Tensor, T_second_first: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) ``T_ctx_tgt`` from an ordered pair's pose: itself for a context after the
    target, inverted (``T_tgt_ctx``) before it."""
    return per_sample(after, T_second_first, invert_transform(T_second_first))
