"""What a rendered world knows that the model must find out: the true motion of a target's
contexts and the scale between the model's depth and the true one. Shared by the probes'
loss scan and the objective scan, which score the loss around the true motion."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from models.geometry import invert_transform

if TYPE_CHECKING:
    from pipeline.benchmarks.probe import World


def true_pair_motions(world: World, first, second) -> torch.Tensor:
    """(M, 4, 4) float64 ``T_second_first`` (metres) for frame indices ``first`` and ``second``
    (sequences or arrays of M)."""
    poses = torch.from_numpy(world.poses).double()  # (F, 4, 4) T_world_cam
    return invert_transform(poses[list(second)]) @ poses[list(first)]


def true_context_motions(world: World, t: int, stride: int = 1) -> torch.Tensor:
    """(2, 4, 4) float64 ``T_ctx_tgt`` for the contexts t-stride and t+stride of target t
    (metres)."""
    return true_pair_motions(world, [t, t], [t - stride, t + stride])


def depth_scale(depth: torch.Tensor, world: World, t: int) -> float:
    """median(predicted) / median(true) depth of frame t over the pixels with a true depth
    (the rendered depth is 0 on the sky): metres into the model's depth units.

    Args:
        depth: (H, W) the model's depth of frame t.
    """
    true = torch.from_numpy(world.depth[t])
    return float(depth[true > 0].median() / true[true > 0].median())
