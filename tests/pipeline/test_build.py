"""Config -> model, optimiser and schedule."""

from __future__ import annotations

import functools

import pytest

from pipeline.build import build_optimizer, build_scheduler, build_sfm_model, lr_factor
from pipeline.config import load_config


def test_paper_model_follows_config() -> None:
    cfg = load_config("cpu", overrides=["pose_net.fusion=learned", "loss.padding_mode=zeros"])
    model = build_sfm_model(cfg)
    assert model.pose_net.two_stream and model.pose_net.fusion == "learned"
    assert model.objective_spec.padding_mode == "zeros"
    assert model.augmentation.noise_patches is not None
    assert model.augmentation.noise_patches.coverage == cfg.augment.noise_patches.coverage
    assert model.augmentation.noise_patches.side_px == cfg.augment.noise_patches.side_px
    jitter = model.augmentation.color_jitter
    assert jitter is not None and jitter.hue == 0.1
    off = build_sfm_model(
        load_config(
            "cpu",
            overrides=[
                "augment.noise_patches.enabled=false",
                "augment.color_jitter.enabled=false",
                "pose_net.two_stream=false",
            ],
        )
    )
    assert off.augmentation.noise_patches is None and off.augmentation.color_jitter is None
    assert off.pose_net.depth_tower is None


def _lrs(cfg, steps: int, steps_per_epoch: int) -> list[tuple[float, float]]:
    """(depth, pose) learning rate of each of the first ``steps`` optimiser steps."""
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    scheduler = build_scheduler(cfg, optimizer, steps_per_epoch)
    lrs = []
    for _step in range(steps):
        lrs.append((optimizer.param_groups[0]["lr"], optimizer.param_groups[1]["lr"]))
        optimizer.step()
        scheduler.step()
    return lrs


def test_two_learning_rates_halved_on_schedule() -> None:
    cfg = load_config("paper")
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    depth_group, pose_group = optimizer.param_groups
    assert depth_group["lr"] == 1e-3 and pose_group["lr"] == 5e-4
    assert optimizer.defaults["betas"] == (0.9, 0.999)
    n_depth = sum(p.numel() for p in model.depth_net.parameters())
    assert sum(p.numel() for p in depth_group["params"]) == n_depth
    # Stepped per optimiser step, 3 steps per epoch: halved every 80 epochs = 240 steps.
    lrs = [depth for depth, _pose in _lrs(cfg, cfg.optim.epochs * 3, steps_per_epoch=3)]
    assert lrs[0] == pytest.approx(1e-3) and lrs[239] == pytest.approx(1e-3)
    assert lrs[240] == pytest.approx(5e-4) and lrs[479] == pytest.approx(5e-4)
    assert lrs[480] == pytest.approx(2.5e-4) and lrs[-1] == pytest.approx(2.5e-4)


def test_warmup_ramps_both_rates_then_the_step_schedule_applies() -> None:
    cfg = load_config(
        "cpu", overrides=["optim.warmup_steps=4", "optim.lr_pose=1e-3", "optim.lr_step_epochs=2"]
    )
    lrs = _lrs(cfg, 8, steps_per_epoch=3)
    depth = [d for d, _p in lrs]
    # Steps 0-3 ramp 1/4 .. 4/4 of 2e-3; halved once 2 epochs (6 steps) have passed.
    assert depth == pytest.approx([5e-4, 1e-3, 1.5e-3, 2e-3, 2e-3, 2e-3, 1e-3, 1e-3])
    assert [p / d for d, p in lrs] == pytest.approx([0.5] * 8)  # the two rates keep their ratio


def test_lr_factor_is_the_product_of_warmup_and_decay() -> None:
    factor = functools.partial(
        lr_factor, steps_per_epoch=10, step_epochs=1, gamma=0.5, warmup_steps=25
    )
    assert factor(0) == pytest.approx(1 / 25)
    assert factor(12) == pytest.approx(0.5 * 13 / 25)  # warm-up outlasts the first epoch
    assert factor(24) == pytest.approx(0.25)
    assert factor(30) == pytest.approx(0.125)
    no_warmup = functools.partial(factor, warmup_steps=0)
    assert no_warmup(0) == 1.0 and no_warmup(9) == 1.0 and no_warmup(10) == 0.5


def test_a_fractional_step_epochs_decays_within_an_epoch() -> None:
    """A --max-steps budget shorter than an epoch keeps the schedule's shape: halving at 40 %
    and 80 % of a 1000-step run over 1382-step epochs is step_epochs = 400 / 1382."""
    factor = functools.partial(
        lr_factor, steps_per_epoch=1382, step_epochs=400 / 1382, gamma=0.5, warmup_steps=0
    )
    assert [factor(s) for s in (0, 399, 400, 799, 800, 999)] == [1, 1, 0.5, 0.5, 0.25, 0.25]
    cfg = load_config("cpu", overrides=["optim.lr_step_epochs=0.5"])
    assert cfg.optim.lr_step_epochs == 0.5
    with pytest.raises(ValueError, match="lr_step_epochs must be > 0"):
        load_config("cpu", overrides=["optim.lr_step_epochs=0"])
