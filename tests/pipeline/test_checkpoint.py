"""Checkpoints: resume continues bit-identically; fine-tune takes weights only."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import make_K

from pipeline.batch import Batch
from pipeline.build import build_optimizer, build_scheduler, build_sfm_model
from pipeline.checkpoint import (
    TrainState,
    checkpoint_config,
    load_checkpoint,
    load_weights,
    restore,
    save_checkpoint,
)
from pipeline.config import load_config
from pipeline.train_loop import train_step

OVERRIDES = [
    "depth_net.width_mult=0.25",
    "pose_net.width_mult=0.25",
    "data.height=32",
    "data.width=48",
    "augment.noise_patches.enabled=false",
]


def batch() -> Batch:
    return Batch(
        rgb_tgt=torch.rand(2, 3, 32, 48), rgb_ctx=torch.rand(2, 2, 3, 32, 48), K=make_K(32, 48, 2)
    )


def setup():
    cfg = load_config("cpu", overrides=OVERRIDES)
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    return cfg, model, optimizer, build_scheduler(cfg, optimizer, steps_per_epoch=1)


def test_resume_continues_exactly(tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg, model, optimizer, scheduler = setup()
    train_step(model, optimizer, batch())
    scheduler.step()
    save_checkpoint(
        tmp_path,
        model=model,
        optimizer=optimizer,
        scheduler=scheduler,
        state=TrainState(step=1, epoch=1, samples_seen=2),
        cfg=cfg,
    )
    # Continue the original run for one step (data drawn from the global RNG).
    expected = train_step(model, optimizer, batch())
    np_draw, py_draw = np.random.rand(), random.random()  # noqa: NPY002 (the global RNG)

    torch.manual_seed(123)  # a fresh process would start from anywhere
    _, model2, optimizer2, scheduler2 = setup()
    checkpoint = load_checkpoint(tmp_path)
    state = restore(checkpoint, model=model2, optimizer=optimizer2, scheduler=scheduler2)
    assert state == TrainState(step=1, epoch=1, samples_seen=2)
    assert scheduler2.last_epoch == 1
    resumed = train_step(model2, optimizer2, batch())
    assert resumed == pytest.approx(expected, rel=1e-6)
    assert (np.random.rand(), random.random()) == (np_draw, py_draw)  # noqa: NPY002
    for a, b in zip(model.state_dict().values(), model2.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)


def test_checkpoint_carries_config_and_loads_weights_only(tmp_path: Path) -> None:
    cfg, model, optimizer, scheduler = setup()
    save_checkpoint(
        tmp_path, model=model, optimizer=optimizer, scheduler=scheduler, state=TrainState(), cfg=cfg
    )
    checkpoint = load_checkpoint(tmp_path / "checkpoint.pt")
    assert checkpoint_config(checkpoint) == cfg
    assert not any(k.startswith("module.") for k in checkpoint["depth_net"])
    assert isinstance(checkpoint["code_version"], str) and checkpoint["code_version"]
    fresh = build_sfm_model(checkpoint_config(checkpoint))
    load_weights(fresh, checkpoint)
    for a, b in zip(model.state_dict().values(), fresh.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="not a checkpoint"):
        load_checkpoint(tmp_path / "missing")


def test_a_checkpoint_of_the_old_per_epoch_schedule_refuses_to_resume(tmp_path: Path) -> None:
    cfg, model, optimizer, _ = setup()
    old_schedule = torch.optim.lr_scheduler.StepLR(optimizer, step_size=8, gamma=0.5)
    save_checkpoint(
        tmp_path,
        model=model,
        optimizer=optimizer,
        scheduler=old_schedule,
        state=TrainState(step=4),
        cfg=cfg,
    )
    checkpoint = load_checkpoint(tmp_path)
    _, model2, optimizer2, scheduler2 = setup()
    with pytest.raises(ValueError, match=r"old per-epoch learning-rate schedule.*--init-from"):
        restore(checkpoint, model=model2, optimizer=optimizer2, scheduler=scheduler2)
    load_weights(model2, checkpoint)  # the weights still serve a fine-tune or an evaluation
