"""Training checkpoints: one file with everything needed to resume or to evaluate.

``checkpoint.pt`` in a checkpoint directory (what Ray Train's ``Checkpoint`` wraps) holds the
*unwrapped* depth and pose networks (never a DDP ``module.`` prefix), optimiser, scheduler,
``TrainState``, the RNG states of torch, numpy and Python, the resolved config and the code
version, and, when training keeps one (``optim.weight_average_decay``), the moving average of
the weights (``pipeline.averaging``). Evaluation rebuilds the model from the stored config
alone; a fine-tune loads only the network weights (``load_weights``), with its own optimiser
and schedule. Both take the averaged weights when the checkpoint has them: those are the
ones training validated; only a resume (``restore``) goes back to the trained weights.
"""

from __future__ import annotations

import dataclasses
import random
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.sfm import SfMModel
from pipeline.averaging import AVERAGED_NETWORKS, WeightAverage
from pipeline.config import TrainConfig, config_from_dict, to_dict

CHECKPOINT_FILE = "checkpoint.pt"
FORMAT_VERSION = 1
# The checkpoint key of the weight average's state (absent when training kept none).
AVERAGE_KEY = "weight_average"


@dataclasses.dataclass
class TrainState:
    """Where training is: optimiser steps taken, epochs finished, samples consumed."""

    step: int = 0
    epoch: int = 0
    samples_seen: int = 0


def code_version(checkout: Path | None = None) -> str:
    """The git commit of the code that is running (or of ``checkout``), "unknown" outside one."""
    try:
        result = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=checkout or Path(__file__).resolve().parent,
            timeout=5,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return result.stdout.strip()


# The legacy global numpy RNG is saved on purpose: it is what third-party code draws from.
def rng_state() -> dict[str, Any]:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),  # noqa: NPY002
        "python": random.getstate(),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    random.setstate(state["python"])


def save_checkpoint(
    directory: str | Path,
    *,
    model: SfMModel,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    state: TrainState,
    cfg: TrainConfig,
    average: WeightAverage | None = None,
) -> Path:
    """Write ``checkpoint.pt`` into ``directory`` (created); returns its path."""
    path = Path(directory) / CHECKPOINT_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    contents = {
        "format_version": FORMAT_VERSION,
        "depth_net": model.depth_net.state_dict(),
        "pose_net": model.pose_net.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "state": dataclasses.asdict(state),
        "rng": rng_state(),
        "config": to_dict(cfg),
        "code_version": code_version(),
    }
    if average is not None:
        contents[AVERAGE_KEY] = average.state_dict()
    torch.save(contents, path)
    return path


def load_checkpoint(directory: str | Path) -> dict[str, Any]:
    """Read a checkpoint directory (or the ``checkpoint.pt`` file itself)."""
    path = Path(directory)
    if path.is_dir():
        path = path / CHECKPOINT_FILE
    if not path.is_file():
        raise ValueError(f"{path} does not exist: not a checkpoint of this project")
    # weights_only=False: the file also holds numpy/python RNG states; only load your own runs.
    checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    if checkpoint.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: checkpoint format {checkpoint.get('format_version')}, this "
            f"code reads {FORMAT_VERSION}"
        )
    return checkpoint


def checkpoint_config(checkpoint: dict[str, Any]) -> TrainConfig:
    """The resolved config a checkpoint was trained with."""
    return config_from_dict(checkpoint["config"])


def load_weights(model: SfMModel, checkpoint: dict[str, Any], *, averaged: bool = True) -> None:
    """Load both networks' weights only (fine-tune initialisation, evaluation).

    ``averaged``: the weight average's networks when the checkpoint has an average (else,
    and with False, the trained weights).
    """
    source = checkpoint[AVERAGE_KEY] if averaged and AVERAGE_KEY in checkpoint else checkpoint
    for name in AVERAGED_NETWORKS:
        getattr(model, name).load_state_dict(source[name])


def restore_average(checkpoint: dict[str, Any], average: WeightAverage) -> None:
    """Continue ``average`` from the checkpoint's, if it has one; otherwise leave it as it
    is (a run that turns averaging on at a resume starts it from the restored weights)."""
    if AVERAGE_KEY in checkpoint:
        average.load_state_dict(checkpoint[AVERAGE_KEY])


def restore(
    checkpoint: dict[str, Any],
    *,
    model: SfMModel,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
) -> TrainState:
    """Resume exactly: the trained weights, optimiser, schedule, RNG; returns the saved
    ``TrainState``. (The weight average, if any: ``restore_average``.)"""
    if isinstance(scheduler, torch.optim.lr_scheduler.LambdaLR) and (
        "lr_lambdas" not in checkpoint["scheduler"]
    ):
        # Before optim.warmup_steps the schedule was a StepLR stepped once per epoch; its
        # position cannot be carried over to a per-step schedule exactly.
        raise ValueError(
            "this checkpoint was written with the old per-epoch learning-rate schedule and "
            "cannot be resumed by this code; start a new run from its weights with --init-from"
        )
    load_weights(model, checkpoint, averaged=False)
    optimizer.load_state_dict(checkpoint["optimizer"])
    scheduler.load_state_dict(checkpoint["scheduler"])
    set_rng_state(checkpoint["rng"])
    return TrainState(**checkpoint["state"])
