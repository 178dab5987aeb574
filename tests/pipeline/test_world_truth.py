"""What a rendered world knows: its true context motions (T_ctx_tgt, at a stride) and the scale
between a predicted depth and its own, checked on a world whose answer is known by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.benchmarks.probe import World
from pipeline.benchmarks.world_truth import depth_scale, true_context_motions


def straight_world(frames: int = 6) -> World:
    """A camera driving 1 m a frame along its own +z (T_world_cam), sky in the top row."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 2, 3] = np.arange(frames, dtype=float)
    depth = np.full((frames, 4, 4), 10.0, dtype=np.float32)
    depth[:, 0] = 0.0  # no depth on the sky
    return World(
        np.zeros((frames, 4, 4, 3), np.uint8), [], depth, poses, np.eye(3, dtype=np.float32)
    )


@pytest.mark.parametrize("stride", [1, 2])
def test_the_contexts_see_the_target_ahead_and_behind_by_the_stride(stride: int) -> None:
    motions = true_context_motions(straight_world(), 3, stride)
    assert motions.shape == (2, 4, 4)
    # T_ctx_tgt maps the target's origin into the context: the earlier context sees it
    # `stride` metres ahead, the later one `stride` metres behind.
    torch.testing.assert_close(
        motions[0, :3, 3], torch.tensor([0.0, 0.0, stride], dtype=torch.float64)
    )
    torch.testing.assert_close(
        motions[1, :3, 3], torch.tensor([0.0, 0.0, -stride], dtype=torch.float64)
    )
    torch.testing.assert_close(
        motions[:, :3, :3], torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
    )


def test_depth_scale_is_the_median_ratio_over_pixels_with_a_true_depth() -> None:
    world = straight_world()
    predicted = torch.full((4, 4), 25.0)
    predicted[0] = 1000.0  # the sky's prediction must not count
    assert depth_scale(predicted, world, 2) == pytest.approx(2.5)
