"""The batch contract between data loading and the model.

Keys are plain strings; images are float32 in [0, 1]; contexts follow the config's
``data.context_offsets`` order; ``K`` is at the resolution of the images.
"""

from __future__ import annotations

from typing import TypedDict

import torch


class Batch(TypedDict):
    rgb_tgt: torch.Tensor  # (B, 3, H, W)
    rgb_ctx: torch.Tensor  # (B, N, 3, H, W)
    K: torch.Tensor  # (B, 3, 3)


def batch_to(batch: Batch, device: torch.device) -> Batch:
    """Move every tensor of a batch to ``device`` (non-blocking where possible)."""
    return Batch(
        rgb_tgt=batch["rgb_tgt"].to(device, non_blocking=True),
        rgb_ctx=batch["rgb_ctx"].to(device, non_blocking=True),
        K=batch["K"].to(device, non_blocking=True),
    )
