"""The label-free pair terms (models.pair_terms): static pair, rotation pair, static view."""

from __future__ import annotations

import pytest
import torch
from helpers import make_K, quiet_config, smooth_texture, tiny_batch, to_tensor, training_twins

from models.geometry import pose_vec_to_transform, warp_image
from models.losses import photometric_error
from models.options import Pressures
from models.pair_terms import rotation_pair_error, static_pair_share, static_view_error
from models.sfm import SfMModel
from pipeline.build import build_sfm_model
from pipeline.config import load_config


def test_static_pair_share_is_scale_free_and_pushes_only_the_static_pairs() -> None:
    generator = torch.Generator().manual_seed(0)
    moving = torch.randn(8, 6, generator=generator)
    # A net that answers a frame paired with itself like a true pair scores 2 (translation
    # and rotation shares of 1); one that answers the identity scores 0.
    torch.testing.assert_close(static_pair_share(moving, moving), torch.tensor(2.0))
    assert float(static_pair_share(torch.zeros(8, 6), moving)) == 0.0
    half = moving.clone()
    half[:, :3] *= 0.5
    torch.testing.assert_close(static_pair_share(half, moving), torch.tensor(1.5))
    # Scaling every motion alike (the free monocular scale) does not lower it ...
    torch.testing.assert_close(static_pair_share(3 * half, 3 * moving), torch.tensor(1.5))
    # ... and its gradient reaches the static pairs only.
    static, true = moving.clone().requires_grad_(True), moving.clone().requires_grad_(True)
    static_pair_share(static, true).backward()
    assert static.grad is not None and static.grad.abs().sum() > 0 and true.grad is None


def test_rotation_pair_error_scores_the_rotation_only() -> None:
    true = torch.tensor([[0.0, 0, 0, 0, 0.02, 0], [0.0, 0, 0, 0, -0.01, 0]])
    predicted = true.clone()
    predicted[:, :3] = torch.tensor([0.3, -0.1, 0.5])  # any step: not scored
    assert float(rotation_pair_error(predicted, true)) == 0.0
    predicted[0, 4] += 0.06
    torch.testing.assert_close(rotation_pair_error(predicted, true), torch.tensor(0.01))


def static_view(pose_vec: list[float], depth_m: float) -> torch.Tensor:
    """``static_view_error`` of a textured image warped onto itself with one motion, at a
    constant depth."""
    image = to_tensor(smooth_texture(48, 64, seed=3))
    K = make_K(48, 64)
    depth = torch.full((1, 1, 48, 64), depth_m)
    T = pose_vec_to_transform(torch.tensor([pose_vec]))
    warped, valid = warp_image(image, depth, T, K, padding_mode="border")
    return static_view_error(warped, image, valid, ssim_weight=0.85)


def test_static_view_error_is_zero_at_the_identity_grows_with_the_motion_and_is_scale_free(
) -> None:  # fmt: skip
    assert float(static_view(6 * [0.0], 10.0)) < 1e-5  # float rounding of the identity warp
    step = [0.0, 0.0, 0.4, 0.0, 0.0, 0.0]
    errors = [float(static_view([s * x for x in step], 10.0)) for s in (0.25, 0.5, 1.0)]
    assert 0 < errors[0] < errors[1] < errors[2]
    # The monocular scale: a step and a depth shrunk together move every pixel as before.
    torch.testing.assert_close(
        static_view([0.0, 0.0, 0.1, 0.0, 0.0, 0.0], 2.5), static_view(step, 10.0),
        rtol=1e-4, atol=1e-6,
    )  # fmt: skip
    assert float(static_view([0.0, 0.0, 0.0, 0.0, 0.01, 0.0], 10.0)) > 0  # a turn alone


def test_static_view_error_averages_each_samples_valid_pixels_only() -> None:
    images = torch.cat([to_tensor(smooth_texture(32, 32, seed=seed)) for seed in (1, 2)])
    shifted = images.roll(3, dims=-1)
    valid = torch.zeros(2, 1, 32, 32, dtype=torch.bool)
    valid[0, :, :, :16] = True  # different masks per sample: no sample's mask may touch another
    valid[1, :, 8:, :] = True
    errors = photometric_error(shifted, images, ssim_weight=0.85)  # (2, 1, 32, 32)
    # Oracle: one mean over the union of the samples' own valid pixels, by hand.
    total = errors[0, 0, :, :16].sum() + errors[1, 0, 8:, :].sum()
    expected = total / (32 * 16 + 24 * 32)
    error = static_view_error(shifted, images, valid, ssim_weight=0.85)
    torch.testing.assert_close(error, expected, rtol=1e-6, atol=0)
    with pytest.raises(ValueError, match=r"valid must be \(2, 1, 32, 32\)"):
        static_view_error(shifted, images, valid[:, 0], ssim_weight=0.85)


def test_static_view_term_warps_each_target_with_its_answer_for_itself() -> None:
    sample = tiny_batch()
    tgt, ctx, K = sample["rgb_tgt"], sample["rgb_ctx"], sample["K"]
    weighted, out, expected = training_twins(
        quiet_config("loss.static_view_weight=0.5"), quiet_config(), sample
    )
    error = out.loss.static_view
    assert error is not None and float(error.detach()) > 0 and expected.loss.static_view is None
    torch.testing.assert_close(out.loss.total, expected.loss.total + 0.5 * error, rtol=1e-6, atol=0)
    # Oracle: the pose net on (I, I), the target warped onto itself with the forward's depth.
    disp = out.disps[0]
    T_static = weighted.predict_static_pose(tgt, disp)
    warped, valid = warp_image(tgt, out.depth, T_static, K, padding_mode="border")
    oracle = static_view_error(warped, tgt, valid, ssim_weight=0.85)
    torch.testing.assert_close(error, oracle, rtol=1e-5, atol=1e-7)
    # The pose net and the depth net both get its gradient (the depth is not detached).
    weighted.zero_grad()
    error.backward()
    for net in (weighted.pose_net, weighted.depth_net):
        assert sum(float(p.grad.abs().sum()) for p in net.parameters() if p.grad is not None) > 0
    with torch.no_grad():
        assert weighted.eval()(tgt, ctx, K).loss.static_view is None


def test_static_view_weight_must_not_be_negative() -> None:
    with pytest.raises(ValueError, match=r"loss.static_view_weight must be >= 0"):
        load_config("cpu", overrides=["loss.static_view_weight=-0.1"])
    built = build_sfm_model(quiet_config())
    with pytest.raises(ValueError, match=r"static_view_weight must be >= 0"):
        SfMModel(built.depth_net, built.pose_net, pressures=Pressures(static_view_weight=-1.0))
