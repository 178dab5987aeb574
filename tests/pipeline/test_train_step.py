"""One optimisation step: every network moves, every term comes back as a number."""

from __future__ import annotations

import math

import pytest
import torch
from helpers import make_K

from pipeline.batch import Batch
from pipeline.build import build_optimizer, build_sfm_model
from pipeline.config import load_config
from pipeline.train_loop import train_step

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
    assert set(terms) == {"loss", "photometric", "smoothness", "automask_fraction", "grad_norm"}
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
