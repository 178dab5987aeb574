"""One optimisation step: every network moves, every term comes back as a number."""

from __future__ import annotations

import math

import pytest
import torch
from helpers import make_K

from pipeline.batch import Batch
from pipeline.build import build_optimizer, build_sfm_model
from pipeline.config import load_config
from pipeline.train_step import (
    CollapseWatch,
    TrainingCollapsedError,
    input_gradient_key,
    split_input_gradient_key,
    train_step,
)

TINY = ["depth_net.width_mult=0.25", "pose_net.width_mult=0.25", "data.height=48", "data.width=64"]


def test_train_step_updates_both_networks_and_reports_terms() -> None:
    cfg = load_config("cpu", overrides=TINY)
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    before = {name: p.detach().clone() for name, p in model.named_parameters()}
    batch = Batch(
        rgb_tgt=torch.rand(2, 3, 48, 64), rgb_ctx=torch.rand(2, 2, 3, 48, 64), K=make_K(48, 64, 2)
    )
    terms = train_step(model, optimizer, batch, generator=torch.Generator().manual_seed(0))
    assert set(terms) == {
        "loss",
        "photometric",
        "smoothness",
        "automask_fraction",
        "grad_norm",
        "grad_norm_depth_net",
        "grad_norm_pose_net",
        "grad_norm_depth_net_image_input",
        "grad_norm_pose_net_rgb_input",
        "grad_norm_pose_net_depth_input",
    }
    assert all(isinstance(v, float) and math.isfinite(v) for v in terms.values())
    assert terms["loss"] > terms["photometric"] > 0.0
    for net in ("depth_net", "pose_net"):
        moved = [
            name
            for name, p in model.named_parameters()
            if name.startswith(net) and not torch.equal(p, before[name])
        ]
        assert moved, f"no parameter of {net} changed"


def test_grad_clip_bounds_the_global_norm_and_reports_it_unclipped() -> None:
    cfg = load_config("cpu", overrides=[*TINY, "optim.grad_clip_norm=1e-3"])
    torch.manual_seed(0)
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    batch = Batch(
        rgb_tgt=torch.rand(2, 3, 48, 64), rgb_ctx=torch.rand(2, 2, 3, 48, 64), K=make_K(48, 64, 2)
    )
    terms = train_step(
        model,
        optimizer,
        batch,
        generator=torch.Generator().manual_seed(0),
        grad_clip_norm=cfg.optim.grad_clip_norm,
    )
    # The gradients the optimiser stepped on are still on the parameters.
    clipped = torch.linalg.vector_norm(
        torch.stack([p.grad.norm() for p in model.parameters() if p.grad is not None])
    )
    assert terms["grad_norm"] > 10 * cfg.optim.grad_clip_norm  # the clip really acted
    assert float(clipped) == pytest.approx(cfg.optim.grad_clip_norm, rel=1e-3)


def test_collapse_watch_raises_on_a_dead_network_or_a_non_finite_run() -> None:
    watch = CollapseWatch(patience=3)
    alive = {"loss": 0.07, "grad_norm": 0.02}
    alive |= {"grad_norm_depth_net_image_input": 0.01, "grad_norm_pose_net_rgb_input": 0.01}
    depth_dead = {**alive, "grad_norm_depth_net_image_input": 0.0}
    for step in range(1, 10):  # zero gradients interrupted by a live step never add up
        watch.observe(step, depth_dead if step % 3 else alive)
    watch.observe(10, depth_dead)
    watch.observe(11, depth_dead)
    with pytest.raises(
        TrainingCollapsedError, match=r"step 12: .* the depth_net's image input layer for 3 steps"
    ):
        watch.observe(12, depth_dead)
    with pytest.raises(TrainingCollapsedError, match="not both finite"):
        CollapseWatch(patience=0).observe(1, {**alive, "loss": math.nan})
    off = CollapseWatch(patience=0)
    for step in range(100):
        off.observe(step, {**depth_dead, "grad_norm_pose_net_rgb_input": 0.0})


def test_a_saturated_depth_net_gets_exactly_zero_gradient() -> None:
    """The dead state the watch looks for is real: with every disparity pre-activation
    hugely negative the sigmoid is exactly 0, depth is max_depth everywhere, and no gradient
    reaches the depth net, though the loss is finite and the pose net still learns."""
    cfg = load_config("cpu", overrides=[*TINY, "pose_net.two_stream=false"])
    model = build_sfm_model(cfg)
    with torch.no_grad():
        for name, p in model.depth_net.named_parameters():
            if name.endswith("bias"):
                p.fill_(-200.0)
    optimizer = build_optimizer(cfg, model)
    batch = Batch(
        rgb_tgt=torch.rand(2, 3, 48, 64), rgb_ctx=torch.rand(2, 2, 3, 48, 64), K=make_K(48, 64, 2)
    )
    terms = train_step(model, optimizer, batch, generator=torch.Generator().manual_seed(0))
    assert terms["grad_norm_depth_net"] == 0.0 and terms["grad_norm_pose_net"] > 0.0
    assert terms["grad_norm_depth_net_image_input"] == 0.0
    assert math.isfinite(terms["loss"])
    with pytest.raises(TrainingCollapsedError, match="depth_net's image input"):
        CollapseWatch(patience=1).observe(1, terms)


def test_a_dead_pose_tower_outputs_a_constant_and_only_its_input_gradient_shows_it() -> None:
    """The dead state a 6000-step lr 2e-3 run ended in: one layer of the RGB tower has every
    ReLU off, so the tower's output is its biases whatever the images. The pose net's total
    gradient is still > 0 (those biases learn), so only the input-layer norm can tell."""
    overrides = [*TINY, "pose_net.two_stream=false", "pose_net.group_norm=false"]
    cfg = load_config("cpu", overrides=overrides)
    torch.manual_seed(0)
    model = build_sfm_model(cfg)
    with torch.no_grad():
        model.pose_net.rgb_tower.layers[4].bias.fill_(-1e3)  # third conv: pre-ReLU < 0
    rgb_a, rgb_b = torch.rand(2, 3, 48, 64), torch.rand(2, 3, 48, 64)
    with torch.no_grad():
        pose = model.pose_net(rgb_a, rgb_b)  # (2, 6)
    assert torch.equal(pose[0], pose[1])  # two different pairs, one motion
    optimizer = build_optimizer(cfg, model)
    batch = Batch(
        rgb_tgt=torch.rand(2, 3, 48, 64), rgb_ctx=torch.rand(2, 2, 3, 48, 64), K=make_K(48, 64, 2)
    )
    terms = train_step(model, optimizer, batch, generator=torch.Generator().manual_seed(0))
    assert terms["grad_norm_pose_net"] > 0.0
    assert terms["grad_norm_pose_net_rgb_input"] == 0.0
    assert terms["grad_norm_depth_net_image_input"] > 0.0
    with pytest.raises(TrainingCollapsedError, match=r"pose_net's rgb input layer .*group_norm"):
        CollapseWatch(patience=1).observe(1, terms)


def test_input_gradient_keys_round_trip_and_other_keys_are_not_streams() -> None:
    for network, stream in (("depth_net", "image"), ("pose_net", "rgb"), ("pose_net", "depth")):
        key = input_gradient_key(network, stream)
        assert split_input_gradient_key(key) == (network, stream)
    for other in ("grad_norm", "grad_norm_pose_net", "loss", "grad_norm_pose_net_input"):
        assert split_input_gradient_key(other) is None
