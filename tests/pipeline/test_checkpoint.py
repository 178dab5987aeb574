"""Checkpoints: resume continues bit-identically; fine-tune takes weights only."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import TINY_MODEL, tiny_batch

from pipeline.averaging import WeightAverage
from pipeline.build import build_optimizer, build_scheduler, build_sfm_model
from pipeline.checkpoint import (
    AVERAGE_KEY,
    TrainState,
    checkpoint_config,
    load_checkpoint,
    load_weights,
    restore,
    restore_average,
    save_checkpoint,
)
from pipeline.config import load_config
from pipeline.train_loop import train_step

OVERRIDES = [*TINY_MODEL, "augment.noise_patches.enabled=false"]


def setup():
    cfg = load_config("cpu", overrides=OVERRIDES)
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    return cfg, model, optimizer, build_scheduler(cfg, optimizer, steps_per_epoch=1)


def test_resume_continues_exactly(tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg, model, optimizer, scheduler = setup()
    train_step(model, optimizer, tiny_batch())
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
    expected = train_step(model, optimizer, tiny_batch())
    np_draw, py_draw = np.random.rand(), random.random()  # noqa: NPY002 (the global RNG)

    torch.manual_seed(123)  # a fresh process would start from anywhere
    _, model2, optimizer2, scheduler2 = setup()
    checkpoint = load_checkpoint(tmp_path)
    state = restore(checkpoint, model=model2, optimizer=optimizer2, scheduler=scheduler2)
    assert state == TrainState(step=1, epoch=1, samples_seen=2)
    assert scheduler2.last_epoch == 1
    resumed = train_step(model2, optimizer2, tiny_batch())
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


def assert_same_weights(a: torch.nn.Module, b: torch.nn.Module) -> None:
    for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True):
        torch.testing.assert_close(x, y)


def test_a_weight_average_is_what_evaluation_loads_and_a_resume_continues(
    tmp_path: Path,
) -> None:
    torch.manual_seed(0)
    cfg, model, optimizer, scheduler = setup()
    average = WeightAverage(model, decay=0.9)
    for _ in range(2):
        train_step(model, optimizer, tiny_batch())
        scheduler.step()
        average.update(model)
    save_checkpoint(
        tmp_path,
        model=model,
        optimizer=optimizer,
        scheduler=scheduler,
        state=TrainState(step=2),
        cfg=cfg,
        average=average,
    )
    checkpoint = load_checkpoint(tmp_path)
    assert AVERAGE_KEY in checkpoint

    evaluated = build_sfm_model(cfg)
    load_weights(evaluated, checkpoint)  # evaluation, export, a fine-tune: the average
    assert_same_weights(evaluated, average.model)
    load_weights(evaluated, checkpoint, averaged=False)
    assert_same_weights(evaluated, model)

    # A resume gets the trained weights back, and the average continues where it was.
    _, model2, optimizer2, scheduler2 = setup()
    restore(checkpoint, model=model2, optimizer=optimizer2, scheduler=scheduler2)
    assert_same_weights(model2, model)
    average2 = WeightAverage(model2, decay=0.9)
    restore_average(checkpoint, average2)
    assert average2.updates == 2
    assert_same_weights(average2.model, average.model)
    torch.manual_seed(5)
    train_step(model, optimizer, tiny_batch())
    average.update(model)
    torch.manual_seed(5)
    train_step(model2, optimizer2, tiny_batch())
    average2.update(model2)
    assert_same_weights(average2.model, average.model)


def test_a_checkpoint_without_an_average_loads_its_trained_weights(tmp_path: Path) -> None:
    cfg, model, optimizer, scheduler = setup()
    save_checkpoint(
        tmp_path, model=model, optimizer=optimizer, scheduler=scheduler, state=TrainState(), cfg=cfg
    )
    checkpoint = load_checkpoint(tmp_path)
    assert AVERAGE_KEY not in checkpoint
    average = WeightAverage(model, decay=0.9)
    restore_average(checkpoint, average)  # nothing to continue: stays at the model's weights
    assert average.updates == 0
    assert_same_weights(average.model, model)


def trained_two_steps():
    """cfg, model, optimizer, scheduler and weight average after two training steps."""
    torch.manual_seed(0)
    cfg, model, optimizer, scheduler = setup()
    average = WeightAverage(model, 0.9)
    for _ in range(2):
        train_step(model, optimizer, tiny_batch())
        scheduler.step()
        average.update(model)
    return cfg, model, optimizer, scheduler, average


def test_a_probe_continues_a_run_at_its_own_learning_rates(tmp_path: Path) -> None:
    """benchmark probe --continue-from: the run's trained weights, Adam moments and weight
    average, but the rates the probe was built with (its question is another rate)."""
    from pipeline.benchmarks.probe import continue_from

    cfg, model, optimizer, scheduler, average = trained_two_steps()
    save_checkpoint(tmp_path, model=model, optimizer=optimizer, scheduler=scheduler,
                    state=TrainState(step=2), cfg=cfg, average=average)  # fmt: skip

    low = load_config("cpu", overrides=[*OVERRIDES, "optim.lr_depth=1e-5", "optim.lr_pose=2e-6",
                                         "optim.warmup_steps=0"])  # fmt: skip
    model2 = build_sfm_model(low)
    optimizer2 = build_optimizer(low, model2)
    average2 = WeightAverage(model2, 0.9)
    continue_from(str(tmp_path), model2, optimizer2, average2)
    for a, b in zip(model.state_dict().values(), model2.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)
    for a, b in zip(average.model.state_dict().values(), average2.model.state_dict().values(),
                    strict=True):  # fmt: skip
        torch.testing.assert_close(a, b)
    assert average2.updates == 2
    moments = [s["exp_avg"] for s in optimizer2.state.values()]
    expected = [s["exp_avg"] for s in optimizer.state.values()]
    assert len(moments) == len(expected) > 0
    for a, b in zip(expected, moments, strict=True):
        torch.testing.assert_close(a, b)
    scheduler2 = build_scheduler(low, optimizer2, steps_per_epoch=1000)
    assert scheduler2.get_last_lr() == pytest.approx([1e-5, 2e-6])  # depth, pose: not the run's


def test_a_probe_saves_the_state_it_scored_for_its_readers(tmp_path: Path) -> None:
    """benchmark probe --save-checkpoint: load_model (tower-response) reads the weight average
    the probe scored, and a probe that continues from it takes up the trained weights."""
    from pipeline.benchmarks.probe import continue_from, save_probe_state
    from pipeline.inference import load_model

    cfg, model, optimizer, scheduler, average = trained_two_steps()
    save_probe_state(str(tmp_path), model, optimizer, scheduler, average, cfg, steps=2)
    loaded, loaded_cfg = load_model(str(tmp_path))
    assert loaded_cfg == cfg
    assert_same_weights(loaded, average.model)
    assert any(
        (a != b).any()
        for a, b in zip(
            model.state_dict().values(), average.model.state_dict().values(), strict=True
        )
    )
    model2 = build_sfm_model(cfg)
    average2 = WeightAverage(model2, 0.9)
    continue_from(str(tmp_path), model2, build_optimizer(cfg, model2), average2)
    assert_same_weights(model2, model)
