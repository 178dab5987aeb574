"""The composition term: the contexts' own pair against its motions through the target."""

from __future__ import annotations

import pytest
import torch
from helpers import quiet_config, tiny_batch, training_twins

from models.geometry import invert_transform, transform_to_pose_vec
from models.pair_terms import composition_error
from pipeline.config import load_config


def test_composition_error_is_zero_at_the_composition_and_scale_free() -> None:
    composed = torch.tensor([[0.1, 0.0, -1.0, 0.0, 0.02, 0.0], [0.0, 0.1, -2.0, 0.01, 0.0, 0.0]])
    assert float(composition_error(composed, composed)) < 1e-9
    predicted = composed.clone()
    predicted[:, 2] *= 0.5  # half the forward step: an image reader's answer to a long pair
    # Oracle: mean |dt|_1 over the mean |t|_2, the rotations exact.
    lengths = composed[:, :3].norm(dim=-1).mean()
    expected = (0.5 * composed[:, 2].abs()).mean() / lengths
    torch.testing.assert_close(composition_error(predicted, composed), expected, rtol=1e-5, atol=0)
    # The monocular scale is arbitrary: scaling both translations changes nothing.
    scale = torch.tensor([3.0, 3.0, 3.0, 1.0, 1.0, 1.0])
    torch.testing.assert_close(
        composition_error(predicted * scale, composed * scale),
        composition_error(predicted, composed),
    )


def test_composition_error_without_rotation_scores_the_translation_alone() -> None:
    composed = torch.tensor([[0.1, 0.0, -1.0, 0.0, 0.002, 0.0], [0.0, 0.1, -2.0, 0.001, 0.0, 0.0]])
    predicted = composed.clone()
    predicted[:, 4] += 0.01  # a turn error five times the turn: large in the rotation part
    assert float(composition_error(predicted, composed)) > 1.0
    assert float(composition_error(predicted, composed, include_rotation=False)) < 1e-9
    predicted[:, 2] *= 0.5
    lengths = composed[:, :3].norm(dim=-1).mean()
    expected = (0.5 * composed[:, 2].abs()).mean() / lengths  # oracle: the translation part
    torch.testing.assert_close(
        composition_error(predicted, composed, include_rotation=False), expected, rtol=1e-5, atol=0
    )


def test_composition_error_never_moves_the_composed_motion() -> None:
    predicted = torch.randn(4, 6, requires_grad=True)
    composed = torch.randn(4, 6, requires_grad=True)
    composition_error(predicted, composed).backward()
    assert composed.grad is None
    assert predicted.grad is not None and predicted.grad.abs().sum() > 0


@pytest.mark.parametrize(("two_stream", "rotation"), [(True, True), (False, True), (True, False)])
def test_composition_term_scores_the_contexts_pair_against_its_composed_motion(
    two_stream: bool, rotation: bool
) -> None:
    sample = tiny_batch()
    tgt, ctx, K = sample["rgb_tgt"], sample["rgb_ctx"], sample["K"]
    B, _, _, H, W = ctx.shape
    stream = f"pose_net.two_stream={str(two_stream).lower()}"
    term = ["loss.composition_weight=2.0", f"loss.composition_rotation={str(rotation).lower()}"]
    weighted, out, expected = training_twins(
        quiet_config(*term, stream), quiet_config(stream), sample
    )
    error = out.loss.composition
    assert error is not None and float(error.detach()) > 0 and expected.loss.composition is None
    torch.testing.assert_close(out.T_ctx_tgt, expected.T_ctx_tgt, rtol=0, atol=0)
    torch.testing.assert_close(out.loss.total, expected.loss.total + 2.0 * error, rtol=1e-6, atol=0)

    # Oracle: the pose net on (c0, c1), against T_c1_t inv(T_c0_t) of the forward's own motions.
    disps = [None, None]
    if two_stream:
        with torch.no_grad():
            # Batched over the contexts as the forward does (the rounding differs otherwise).
            flat = weighted.depth_net(ctx.reshape(B * 2, 3, H, W))[0]
            disps = list(flat.reshape(B, 2, 1, H, W).unbind(dim=1))
    predicted = weighted._pose_vec(ctx[:, 0], ctx[:, 1], *disps, None)
    composed = out.T_ctx_tgt[:, 1] @ invert_transform(out.T_ctx_tgt[:, 0])
    oracle = composition_error(
        predicted, transform_to_pose_vec(composed), include_rotation=rotation
    )
    torch.testing.assert_close(error, oracle, rtol=1e-5, atol=0)

    # Its gradient reaches the pose net through the long pair only: the same as the oracle's
    # with the composition a constant.
    weighted.zero_grad()
    error.backward()
    term_grads = [p.grad.clone() for p in weighted.pose_net.parameters() if p.grad is not None]
    weighted.zero_grad()
    composition_error(
        predicted, transform_to_pose_vec(composed).detach(), include_rotation=rotation
    ).backward()
    oracle_grads = [p.grad for p in weighted.pose_net.parameters() if p.grad is not None]
    assert len(term_grads) == len(oracle_grads) > 0
    for a, b in zip(term_grads, oracle_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-7)
    with torch.no_grad():
        assert weighted.eval()(tgt, ctx, K).loss.composition is None


def test_composition_term_needs_two_contexts_in_time_order() -> None:
    with pytest.raises(ValueError, match=r"composition_weight needs two data.context_offsets"):
        load_config("cpu", overrides=["loss.composition_weight=1", "data.context_offsets=[-1]"])
    with pytest.raises(ValueError, match=r"composition_weight must be >= 0"):
        load_config("cpu", overrides=["loss.composition_weight=-1"])
