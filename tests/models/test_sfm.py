"""The SfM composition: shapes, pose directions, clean loss targets, gradients, overfitting."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F
from helpers import make_K, twin_models, wall_and_ground_triplet

from models.geometry import invert_transform, mirror_pose_vec, transform_to_pose_vec
from models.losses import LossTerms, multiscale_loss
from models.sfm import SfMModel, SfMOutput
from pipeline.build import build_optimizer, build_sfm_model
from pipeline.config import TrainConfig, load_config


def small_config(*overrides: str) -> TrainConfig:
    """The cpu preset at quarter width, whole-sample mirror off unless asked for: the tests
    here compare a training forward with the recomputed objective of the same sample."""
    base = ["depth_net.width_mult=0.25", "pose_net.width_mult=0.25"]
    return load_config("cpu", overrides=[*base, "augment.mirror_probability=0", *overrides])


@pytest.mark.parametrize("two_stream", [True, False])
@pytest.mark.parametrize(("height", "width"), [(320, 320), (375, 1242)])
def test_sfm_output_shapes(two_stream: bool, height: int, width: int) -> None:
    model = build_sfm_model(small_config(f"pose_net.two_stream={str(two_stream).lower()}"))
    model.eval()
    with torch.no_grad():
        out = model(
            torch.rand(1, 3, height, width),
            torch.rand(1, 2, 3, height, width),
            make_K(height, width),
        )
    assert tuple(out.disps[0].shape[-2:]) == (height, width)
    assert len(out.disps) == 4
    assert out.depth.shape == (1, 1, height, width)
    assert out.T_ctx_tgt.shape == (1, 2, 4, 4)
    assert out.warped.shape == (1, 2, 3, height, width)
    # The optional training terms (static and rotation pairs) are off: None.
    assert out.loss.static_pair is None and out.loss.rotation_pair is None
    for term in (t for t in out.loss if t is not None):
        assert term.shape == () and torch.isfinite(term)


def test_pose_pairs_are_temporally_ordered_and_inverted_for_past_contexts() -> None:
    model = build_sfm_model(small_config())
    model.eval()
    H, W = 64, 64
    tgt, ctx = torch.rand(1, 3, H, W), torch.rand(1, 2, 3, H, W)
    with torch.no_grad():
        out = model(tgt, ctx, make_K(H, W))
        disp_tgt = model.depth_net(tgt)[0]
        disp_prev, disp_next = (model.depth_net(ctx[:, i])[0] for i in range(2))
        # offset -1: P(I_{t-1}, I_t) = T_t_{t-1}, inverted to T_{t-1}_t
        T_prev_tgt = invert_transform(model.predict_pose(ctx[:, 0], tgt, disp_prev, disp_tgt))
        # offset +1: P(I_t, I_{t+1}) = T_{t+1}_t, used directly
        T_next_tgt = model.predict_pose(tgt, ctx[:, 1], disp_tgt, disp_next)
    torch.testing.assert_close(out.T_ctx_tgt[:, 0], T_prev_tgt, atol=1e-6, rtol=0)
    torch.testing.assert_close(out.T_ctx_tgt[:, 1], T_next_tgt, atol=1e-6, rtol=0)


def clean_loss(
    model: SfMModel, out: SfMOutput, tgt: torch.Tensor, ctx: torch.Tensor, K: torch.Tensor
) -> LossTerms:
    """The objective recomputed from clean images with the model's predicted geometry."""
    H, W = tgt.shape[-2:]
    inv_depths = [
        model.inv_depth(F.interpolate(d, size=(H, W), mode="bilinear", align_corners=False))
        for d in out.disps
    ]
    warps = [model.warp_contexts(ctx, 1.0 / inv, out.T_ctx_tgt, K) for inv in inv_depths]
    return multiscale_loss(
        tgt,
        ctx,
        [warped for warped, _ in warps],
        inv_depths,
        ssim_weight=model.objective_spec.ssim_weight,
        smoothness_weight=model.objective_spec.smoothness_weight,
        automask=False,
    )


def test_noise_patches_reach_pose_inputs_but_never_the_loss_images() -> None:
    # Auto-mask off so that the loss has no randomness of its own and can be recomputed.
    cfg = small_config("loss.automask=false", "augment.color_jitter.enabled=false")
    model = build_sfm_model(cfg)
    model.train()
    H, W = 64, 96
    tgt, ctx, K = torch.rand(2, 3, H, W), torch.rand(2, 2, 3, H, W), make_K(H, W, 2)
    out = model(tgt, ctx, K, generator=torch.Generator().manual_seed(0))

    # The loss is exactly the objective on the clean images with the predicted geometry.
    clean = clean_loss(model, out, tgt, ctx, K)
    torch.testing.assert_close(out.loss.total, clean.total)
    torch.testing.assert_close(out.warped, model.warp_contexts(ctx, out.depth, out.T_ctx_tgt, K)[0])

    # ... while the pose net did see patched inputs: without patches its output differs.
    model.augmentation = model.augmentation._replace(noise_patches=None)
    unpatched = model(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
    assert not torch.allclose(unpatched.T_ctx_tgt, out.T_ctx_tgt)
    # Evaluation never applies them.
    patches = build_sfm_model(cfg).augmentation.noise_patches
    model.augmentation = model.augmentation._replace(noise_patches=patches)
    model.eval()
    with torch.no_grad():
        eval_a = model(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
        eval_b = model(tgt, ctx, K, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(eval_a.T_ctx_tgt, eval_b.T_ctx_tgt)


@pytest.mark.parametrize("detach", [True, False])
def test_detach_depth_controls_gradient_from_pose_into_depth_net(detach: bool) -> None:
    model = build_sfm_model(small_config(f"pose_net.detach_depth={str(detach).lower()}"))
    model.train()
    model.augmentation = model.augmentation._replace(noise_patches=None)
    out = model(torch.rand(1, 3, 64, 64), torch.rand(1, 2, 3, 64, 64), make_K(64, 64))
    grads = torch.autograd.grad(
        out.T_ctx_tgt.sum(), list(model.depth_net.parameters()), allow_unused=True
    )
    reaches = any(g is not None and bool(g.abs().sum() > 0) for g in grads)
    assert reaches is (not detach)


def test_color_jitter_changes_network_inputs_not_loss_targets() -> None:
    cfg = small_config(
        "loss.automask=false",
        "augment.noise_patches.enabled=false",
        "augment.color_jitter.probability=1.0",
    )
    model = build_sfm_model(cfg)
    model.train()
    tgt, ctx, K = torch.rand(1, 3, 64, 64), torch.rand(1, 2, 3, 64, 64), make_K(64, 64)
    jittered = model(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
    model.augmentation = model.augmentation._replace(color_jitter=None)
    plain = model(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
    assert not torch.allclose(jittered.disps[0], plain.disps[0])  # the nets saw other pixels
    torch.testing.assert_close(jittered.loss.total, clean_loss(model, jittered, tgt, ctx, K).total)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("two_stream", "group_norm", "lr"),
    [(True, False, 5e-4), (False, False, 5e-4), (True, True, 2e-4)],
)
def test_overfit_one_batch_halves_photometric_loss(
    two_stream: bool, group_norm: bool, lr: float
) -> None:
    # 80 steps on one rendered (t-1, t, t+1) sample: the photometric loss can only fall by
    # more than half if gradients flow through depth, pose and the warp together. Noise
    # patches and jitter are off (they are regularisers, not part of what is being proven).
    # With GroupNorm (the cpu preset's pose towers) the same step size moves the pose much
    # further: at 5e-4 its translation overshoots on this single sample (loss 0.257 -> 0.226),
    # at 2e-4 it fits (0.257 -> 0.045).
    cfg = small_config(
        f"pose_net.two_stream={str(two_stream).lower()}",
        f"pose_net.group_norm={str(group_norm).lower()}",
        "augment.noise_patches.enabled=false",
        "augment.color_jitter.enabled=false",
        "depth_net.width_mult=0.5",
        "pose_net.width_mult=0.5",
    )
    cfg = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim, lr_depth=lr, lr_pose=lr))
    torch.manual_seed(0)
    model = build_sfm_model(cfg)
    model.train()
    optimizer = build_optimizer(cfg, model)
    batch = wall_and_ground_triplet(64, 96)
    generator = torch.Generator().manual_seed(0)
    losses = []
    for step in range(80):
        out = model(batch["rgb_tgt"], batch["rgb_ctx"], batch["K"], generator=generator)
        optimizer.zero_grad()
        out.loss.total.backward()
        if step == 0:
            for net in (model.depth_net, model.pose_net):
                assert all(p.grad is not None for p in net.parameters())
                assert sum(float(p.grad.abs().sum()) for p in net.parameters()) > 0
        optimizer.step()
        losses.append(out.loss.photometric.item())
    first, last = losses[0], min(losses[-5:])
    assert last < 0.5 * first, f"photometric loss {first:.4f} -> {last:.4f}"


def test_inference_helpers_match_the_training_forward() -> None:
    model = build_sfm_model(small_config())
    model.eval()
    tgt, ctx, K = torch.rand(1, 3, 64, 64), torch.rand(1, 2, 3, 64, 64), make_K(64, 64)
    with torch.no_grad():
        out = model(tgt, ctx, K)
        depth = model.predict_depth(tgt)
    torch.testing.assert_close(depth, out.depth)
    assert float(depth.min()) >= 0.1 and float(depth.max()) <= 100.0  # the minmax range


def test_reversal_trains_on_the_sample_played_backwards_and_never_acts_in_eval() -> None:
    """With probability 1 a training forward is exactly the plain forward of the sample with
    its contexts swapped: the pose net is asked for the motions to t+1 and from t-1 reversed."""
    H, W, B = 32, 48, 2
    tgt, ctx, K = torch.rand(B, 3, H, W), torch.rand(B, 2, 3, H, W), make_K(H, W, B)
    reversing = build_sfm_model(small_config("augment.reversal_probability=1.0"))
    plain = build_sfm_model(small_config())
    plain.load_state_dict(reversing.state_dict())
    after_draw = torch.Generator().manual_seed(0)
    torch.rand(B, generator=after_draw)  # the reversal's per-sample draw
    with torch.no_grad():
        out = reversing.train()(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
        expected = plain.train()(tgt, ctx[:, [1, 0]], K, generator=after_draw)
        torch.testing.assert_close(out.loss.total, expected.loss.total, rtol=1e-6, atol=0)
        torch.testing.assert_close(out.T_ctx_tgt, expected.T_ctx_tgt, rtol=0, atol=1e-6)
        in_eval = reversing.eval()(tgt, ctx, K)
        plain_eval = plain.eval()(tgt, ctx, K)
    torch.testing.assert_close(in_eval.loss.total, plain_eval.loss.total, rtol=1e-6, atol=0)


def test_retargeting_trains_on_the_first_frame_with_contexts_ahead_and_averaged_sources() -> None:
    """With probability 1 a training forward is the plain forward of the sample re-targeted
    onto frame t-1: contexts t and t+1 at offsets +1 and +2 (pose pairs (I_t-1, I_t) and
    (I_t-1, I_t+1), neither inverted), the loss averaged over the two sources where they see
    the target."""
    H, W, B = 32, 48, 2
    tgt, ctx, K = torch.rand(B, 3, H, W), torch.rand(B, 2, 3, H, W), make_K(H, W, B)
    retargeting = build_sfm_model(small_config("augment.retarget_probability=1.0"))
    ahead = build_sfm_model(
        small_config("data.context_offsets=[1, 2]", "loss.min_over_sources=false")
    )
    ahead.load_state_dict(retargeting.state_dict())
    after_draw = torch.Generator().manual_seed(0)
    torch.rand(B, generator=after_draw)  # the re-targeting's per-sample draw
    moved_ctx = torch.stack([tgt, ctx[:, 1]], dim=1)
    with torch.no_grad():
        out = retargeting.train()(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
        expected = ahead.train()(ctx[:, 0], moved_ctx, K, generator=after_draw)
        torch.testing.assert_close(out.T_ctx_tgt, expected.T_ctx_tgt, rtol=0, atol=1e-6)
        # The objective of the re-targeted sample with its sources averaged where their warps
        # land in view. Only the auto-mask's 1e-5 tie-break noise differs.
        averaged, _, _ = retargeting.objective(
            ctx[:, 0], moved_ctx, K, expected.disps, expected.T_ctx_tgt,
            average_sources=torch.ones(B, dtype=torch.bool),
        )  # fmt: skip
        torch.testing.assert_close(out.loss.total, averaged.total, rtol=0, atol=1e-4)
        # The whole-batch average (monodepth2's ablation) also pays for out-of-view pixels.
        assert float(expected.loss.total) > float(averaged.total)
        in_eval = retargeting.eval()(tgt, ctx, K)
        plain_eval = build_sfm_model(small_config()).eval()
        plain_eval.load_state_dict(retargeting.state_dict())
        torch.testing.assert_close(
            in_eval.loss.total, plain_eval(tgt, ctx, K).loss.total, rtol=1e-6, atol=0
        )


def test_retargeting_decides_pair_order_and_inversion_per_sample() -> None:
    """In a batch where one sample is re-targeted and one is not, each gets the transforms
    its own plain forward gives (augmentations that draw per pair switched off)."""
    H, W = 32, 48
    quiet = ["augment.noise_patches.enabled=false", "augment.color_jitter.enabled=false"]
    retargeting = build_sfm_model(small_config("augment.retarget_probability=0.5", *quiet))
    seed = next(
        s for s in range(100)
        if torch.rand(2, generator=torch.Generator().manual_seed(s)).lt(0.5).tolist()
        == [True, False]
    )  # fmt: skip
    tgt, ctx, K = torch.rand(2, 3, H, W), torch.rand(2, 2, 3, H, W), make_K(H, W, 2)
    behind_and_ahead = build_sfm_model(small_config(*quiet))
    ahead = build_sfm_model(small_config("data.context_offsets=[1, 2]", *quiet))
    for model in (behind_and_ahead, ahead):
        model.load_state_dict(retargeting.state_dict())
    with torch.no_grad():
        out = retargeting.train()(tgt, ctx, K, generator=torch.Generator().manual_seed(seed))
        moved = ahead.eval()(ctx[:1, 0], torch.stack([tgt[:1], ctx[:1, 1]], dim=1), K[:1])
        kept = behind_and_ahead.eval()(tgt[1:], ctx[1:], K[1:])
    torch.testing.assert_close(out.T_ctx_tgt[:1], moved.T_ctx_tgt, rtol=0, atol=1e-6)
    torch.testing.assert_close(out.T_ctx_tgt[1:], kept.T_ctx_tgt, rtol=0, atol=1e-6)
    torch.testing.assert_close(out.depth[:1], moved.depth, rtol=1e-5, atol=0)


def test_static_pair_term_adds_the_weighted_share_of_each_target_paired_with_itself() -> None:
    """Training: the objective plus the weighted static-pair share of (I_t, I_t), drawn after
    everything else, so the rest of the forward is untouched; eval: nothing added."""
    H, W, B = 32, 48, 2
    tgt, ctx, K = torch.rand(B, 3, H, W), torch.rand(B, 2, 3, H, W), make_K(H, W, B)
    weighted, plain = twin_models(small_config("loss.static_pair_weight=0.5"), small_config())
    with torch.no_grad():
        out = weighted.train()(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
        expected = plain.train()(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
        assert expected.loss.static_pair is None
        static = out.loss.static_pair
        assert static is not None and float(static) > 0
        torch.testing.assert_close(out.T_ctx_tgt, expected.T_ctx_tgt, rtol=0, atol=0)
        torch.testing.assert_close(out.loss.photometric, expected.loss.photometric, rtol=0, atol=0)
        torch.testing.assert_close(
            out.loss.total, expected.loss.total + 0.5 * static, rtol=1e-6, atol=0
        )
        assert weighted.eval()(tgt, ctx, K).loss.static_pair is None
    with pytest.raises(ValueError, match=r"loss\.static_pair_weight must be >= 0"):
        small_config("loss.static_pair_weight=-1")


@pytest.mark.parametrize("two_stream", [True, False])
def test_rotation_pair_term_scores_the_turn_of_each_target_and_its_turned_view(
    two_stream: bool,
) -> None:
    H, W, B = 32, 48, 2
    tgt, ctx, K = torch.rand(B, 3, H, W), torch.rand(B, 2, 3, H, W), make_K(H, W, B)
    stream = f"pose_net.two_stream={str(two_stream).lower()}"
    weighted, plain = twin_models(
        small_config("loss.rotation_pair_weight=2.0", stream), small_config(stream)
    )
    with torch.no_grad():
        out = weighted.train()(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
        expected = plain.train()(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
        error = out.loss.rotation_pair
        assert error is not None and float(error) > 0 and expected.loss.rotation_pair is None
        torch.testing.assert_close(out.T_ctx_tgt, expected.T_ctx_tgt, rtol=0, atol=0)
        torch.testing.assert_close(
            out.loss.total, expected.loss.total + 2.0 * error, rtol=1e-6, atol=0
        )
        assert weighted.eval()(tgt, ctx, K).loss.rotation_pair is None
    # Its gradient reaches the pose net.
    weighted.train().zero_grad()
    weighted(tgt, ctx, K, generator=torch.Generator().manual_seed(0)).loss.rotation_pair.backward()
    assert any(
        p.grad is not None and p.grad.abs().sum() > 0 for p in weighted.pose_net.parameters()
    )


def test_mirroring_trains_on_the_flipped_sample_and_never_acts_in_eval() -> None:
    """With probability 1 a training forward is exactly the plain forward of the flipped
    sample (images and cx mirrored), given the same random stream after the mirror's draw."""
    H, W, B = 32, 48, 2
    tgt, ctx, K = torch.rand(B, 3, H, W), torch.rand(B, 2, 3, H, W), make_K(H, W, B)
    K[:, 0, 2] = 20.0  # off-centre, so a forgotten cx flip would change the warp
    mirrored = build_sfm_model(small_config("augment.mirror_probability=1.0"))
    plain = build_sfm_model(small_config())
    plain.load_state_dict(mirrored.state_dict())
    flipped_K = K.clone()
    flipped_K[:, 0, 2] = W - 1 - K[:, 0, 2]
    after_draw = torch.Generator().manual_seed(0)
    torch.rand(B, generator=after_draw)  # the mirror's per-sample draw
    with torch.no_grad():
        out = mirrored.train()(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
        expected = plain.train()(tgt.flip(-1), ctx.flip(-1), flipped_K, generator=after_draw)
        torch.testing.assert_close(out.loss.total, expected.loss.total, rtol=1e-6, atol=0)
        torch.testing.assert_close(out.T_ctx_tgt, expected.T_ctx_tgt, rtol=0, atol=1e-6)
        in_eval = mirrored.eval()(tgt, ctx, K)
        plain_eval = plain.eval()(tgt, ctx, K)
    torch.testing.assert_close(in_eval.loss.total, plain_eval.loss.total, rtol=1e-6, atol=0)


@pytest.mark.parametrize("two_stream", [True, False])
def test_mirror_averaged_pose_is_exactly_mirror_equivariant(two_stream: bool) -> None:
    """With mirror averaging, the motion of a flipped pair is the mirrored motion, for any
    weights; without it an untrained net is not equivariant (so the check has teeth)."""
    model = build_sfm_model(small_config(f"pose_net.two_stream={str(two_stream).lower()}"))
    model.eval()
    torch.manual_seed(3)
    first, second = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        disps = [model.depth_net(x)[0] if two_stream else None for x in (first, second)]
        flipped = [None if d is None else d.flip(-1) for d in disps]

        def pose(a, b, d, mirror_average):  # (B, 6)
            return transform_to_pose_vec(
                model.predict_pose(a, b, *d, mirror_average=mirror_average)
            )

        plain = pose(first, second, disps, False)
        plain_flipped = pose(first.flip(-1), second.flip(-1), flipped, False)
        averaged = pose(first, second, disps, True)
        averaged_flipped = pose(first.flip(-1), second.flip(-1), flipped, True)
    torch.testing.assert_close(averaged_flipped, mirror_pose_vec(averaged), atol=1e-6, rtol=0)
    torch.testing.assert_close(
        averaged, (plain + mirror_pose_vec(plain_flipped)) / 2, atol=1e-6, rtol=0
    )
    assert (plain_flipped - mirror_pose_vec(plain)).abs().max() > 1e-4
