"""The training loop. Today: the single optimisation step every training job runs.

The distributed loop (Ray Train workers, data, checkpoints, tracking) is built around
``train_step`` so that a step can be unit-tested and benchmarked without Ray.
"""

from __future__ import annotations

import torch

from models.sfm import SfMModel
from pipeline.batch import Batch


def train_step(
    model: SfMModel | torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    *,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """Forward, backward and one optimiser step on ``batch``.

    ``model`` is an ``SfMModel`` or a DDP wrapper of one. ``generator`` must live on the
    batch's device: it drives augmentation and the auto-mask tie-break.

    Returns:
        The loss terms as floats, keyed ``loss``, ``photometric``, ``smoothness``,
        ``automask_fraction``.
    """
    model.train()
    out = model(batch["rgb_tgt"], batch["rgb_ctx"], batch["K"], generator=generator)
    optimizer.zero_grad(set_to_none=True)
    out.loss.total.backward()
    optimizer.step()
    terms = out.loss._asdict()
    terms["loss"] = terms.pop("total")
    return {name: float(value.detach()) for name, value in terms.items()}
