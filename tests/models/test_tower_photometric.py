"""The per-tower photometric term: each pose tower's own motion scored by the photometric
objective at scale 0, with the depth detached."""

from __future__ import annotations

import pytest
import torch
from helpers import quiet_config, tiny_batch, training_twins

from models.pressure_terms import PressureBatch
from pipeline.build import build_sfm_model
from pipeline.config import load_config

TERM = "loss.tower_photometric_weight=0.5"


def test_the_term_is_added_to_the_total_and_leaves_the_fused_motion_alone() -> None:
    sample = tiny_batch()
    weighted, out, expected = training_twins(quiet_config(TERM), quiet_config(), sample)
    error = out.loss.tower_photometric
    assert error is not None and float(error.detach()) > 0
    assert expected.loss.tower_photometric is None
    torch.testing.assert_close(out.T_ctx_tgt, expected.T_ctx_tgt, rtol=0, atol=0)
    torch.testing.assert_close(out.loss.total, expected.loss.total + 0.5 * error, rtol=1e-6, atol=0)
    with torch.no_grad():
        tgt, ctx, K = sample["rgb_tgt"], sample["rgb_ctx"], sample["K"]
        assert weighted.eval()(tgt, ctx, K).loss.tower_photometric is None


def test_towers_that_answer_alike_score_the_fused_motions_scale_0_photometric_loss() -> None:
    # Oracle: with both heads giving the same constant answer, each tower's motion is the
    # fused one, so the term is the objective's own photometric loss at scale 0.
    model = build_sfm_model(quiet_config(TERM)).train()
    with torch.no_grad():
        heads = model.pose_net.rgb_head, model.pose_net.depth_head
        for head in heads:
            head.weight.zero_()
        heads[0].bias.copy_(torch.tensor([0.02, -0.01, -0.3, 0.01, 0.03, -0.02]))
        heads[1].bias.copy_(heads[0].bias)
    sample = tiny_batch()
    tgt, ctx, K = sample["rgb_tgt"], sample["rgb_ctx"], sample["K"]
    with torch.no_grad():
        disps, T_ctx_tgt, ctx_disps = model.predict_geometry(tgt, ctx, None)
        term = model.tower_photometric_loss(_batch(model, sample, disps, T_ctx_tgt, ctx_disps))
        fused, _, _ = model.objective(tgt, ctx, K, [disps[0]], T_ctx_tgt, None)
    torch.testing.assert_close(term, fused.photometric, rtol=1e-4, atol=1e-6)


def test_the_terms_gradient_trains_both_towers_and_never_the_depth_net() -> None:
    model = build_sfm_model(quiet_config(TERM)).train()
    sample = tiny_batch()
    tgt, ctx = sample["rgb_tgt"], sample["rgb_ctx"]
    disps, T_ctx_tgt, ctx_disps = model.predict_geometry(tgt, ctx, None)
    model.tower_photometric_loss(_batch(model, sample, disps, T_ctx_tgt, ctx_disps)).backward()
    assert all(p.grad is None or not p.grad.any() for p in model.depth_net.parameters())
    for name, layer in model.pose_net.input_layers().items():
        grads = [p.grad for p in layer.parameters()]
        assert all(g is not None and g.abs().sum() > 0 for g in grads), name


def _batch(model, sample, disps, T_ctx_tgt, ctx_disps) -> PressureBatch:
    """A plain (not re-targeted) batch of clean frames, as ``SfMModel.forward`` builds it."""
    tgt, ctx, K = sample["rgb_tgt"], sample["rgb_ctx"], sample["K"]
    offsets = torch.tensor(model.context_offsets).expand(ctx.shape[0], -1)
    return PressureBatch(tgt, ctx, K, tgt, ctx, disps[0], ctx_disps, T_ctx_tgt, offsets, None, None)


def test_the_term_needs_two_towers_with_their_own_predictions() -> None:
    for overrides in (["pose_net.two_stream=false"], ["pose_net.fusion=concat"]):
        with pytest.raises(ValueError, match="tower_photometric_weight needs two_stream"):
            load_config("cpu", overrides=[TERM, *overrides])
    with pytest.raises(ValueError, match="tower_photometric_weight must be >= 0"):
        load_config("cpu", overrides=["loss.tower_photometric_weight=-1"])
    assert load_config("cpu", overrides=[TERM, "pose_net.fusion=learned"])
