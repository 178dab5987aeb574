"""An exponential moving average of the networks' weights, kept beside the trained ones.

Why: on the learning benchmark the pose net's per-frame motion is noisy from one checkpoint
to the next (held-out 5-frame ATE swinging between 0.034 and 0.051 m between checkpoints 250
steps apart in a 3000-step probe), and an average of the recent weights is a cheaper cure for
that than more data or more steps (the ``cpu`` preset's docstring has the numbers).
The average never feeds back into training: the optimiser steps the trained weights, the
average follows them, and checkpoints, validation and everything downstream (evaluation,
inference, export, a fine-tune's initial weights) use the average when there is one.

The decay ramps up as ``min(decay, (1 + n) / (10 + n))`` after ``n`` updates (the
TensorFlow/timm rule), so the randomly initialised first weights do not linger: with a fixed
0.998 from step 0, the initial weights would still hold e^-3 = 5 % of the average after
1500 steps.
"""

from __future__ import annotations

import copy
from typing import Any

import torch

from models.sfm import SfMModel

# The networks an average covers, by SfMModel attribute (as in checkpoints).
AVERAGED_NETWORKS = ("depth_net", "pose_net")


def ramped_decay(decay: float, updates: int) -> float:
    """The decay applied at update number ``updates`` (0-based): short memory at first."""
    return min(decay, (1.0 + updates) / (10.0 + updates))


class WeightAverage:
    """The moving average of an ``SfMModel``'s weights, as a model of its own (eval mode).

    ``update(model)`` after every optimiser step. Floating-point parameters and buffers are
    averaged; integer buffers (counters) are copied. The averaged model has no gradients.
    """

    def __init__(self, model: SfMModel, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"weight average decay {decay} must be in (0, 1)")
        self.decay = decay
        self.updates = 0
        self.model = copy.deepcopy(model).eval().requires_grad_(False)

    @torch.no_grad()
    def update(self, model: SfMModel) -> None:
        """Move the average towards ``model``'s current weights (the unwrapped SfMModel)."""
        weight = 1.0 - ramped_decay(self.decay, self.updates)
        current = model.state_dict()
        for name, averaged in self.model.state_dict().items():
            if averaged.is_floating_point():
                averaged.lerp_(current[name], weight)
            else:
                averaged.copy_(current[name])
        self.updates += 1

    def state_dict(self) -> dict[str, Any]:
        networks = {name: getattr(self.model, name).state_dict() for name in AVERAGED_NETWORKS}
        return {**networks, "updates": self.updates}  # the decay is in the config

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in AVERAGED_NETWORKS:
            getattr(self.model, name).load_state_dict(state[name])
        self.updates = int(state["updates"])
