"""Config -> model, optimiser and schedule."""

from __future__ import annotations

import pytest

from pipeline.build import build_optimizer, build_scheduler, build_sfm_model
from pipeline.config import load_config


def test_paper_model_follows_config() -> None:
    cfg = load_config("cpu", overrides=["pose_net.fusion=learned", "loss.padding_mode=zeros"])
    model = build_sfm_model(cfg)
    assert model.pose_net.two_stream and model.pose_net.fusion == "learned"
    assert model.padding_mode == "zeros"
    assert model.noise_patches is not None
    assert model.noise_patches.coverage == cfg.augment.noise_patches.coverage
    assert model.noise_patches.side_px == cfg.augment.noise_patches.side_px
    assert model.color_jitter is not None and model.color_jitter.hue == 0.1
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
    assert off.noise_patches is None and off.color_jitter is None
    assert off.pose_net.depth_tower is None


def test_two_learning_rates_halved_on_schedule() -> None:
    cfg = load_config("paper")
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    scheduler = build_scheduler(cfg, optimizer)
    depth_group, pose_group = optimizer.param_groups
    assert depth_group["lr"] == 1e-3 and pose_group["lr"] == 5e-4
    assert optimizer.defaults["betas"] == (0.9, 0.999)
    n_depth = sum(p.numel() for p in model.depth_net.parameters())
    assert sum(p.numel() for p in depth_group["params"]) == n_depth
    lrs = []
    for _epoch in range(cfg.optim.epochs):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    # Halved every 80 epochs: epochs 0-79 at 1e-3, 80-159 at 5e-4, 160-199 at 2.5e-4.
    assert lrs[79] == pytest.approx(1e-3) and lrs[80] == pytest.approx(5e-4)
    assert lrs[159] == pytest.approx(5e-4) and lrs[160] == pytest.approx(2.5e-4)
    assert lrs[-1] == pytest.approx(2.5e-4)
