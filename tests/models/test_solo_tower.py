"""One tower answering alone: the share draw, the pose net's per-sample share, and the SfM
model's training pairs (never in eval)."""

from __future__ import annotations

import pytest
import torch
from helpers import quiet_config

from models.depth_net import normalize_image
from models.pose_net import PoseNet
from models.sample_transforms import solo_tower_shares
from pipeline.build import build_sfm_model
from pipeline.config import load_config


def test_solo_tower_shares_draw_one_tower_alone_with_the_probability() -> None:
    never = solo_tower_shares(1000, 0.0, torch.Generator().manual_seed(0), torch.device("cpu"))
    assert (never == 0.5).all()
    always = solo_tower_shares(1000, 1.0, torch.Generator().manual_seed(0), torch.device("cpu"))
    assert set(always.tolist()) == {0.0, 1.0}
    assert 0.4 < float(always.mean()) < 0.6  # the RGB and the depth tower alike
    some = solo_tower_shares(4000, 0.25, torch.Generator().manual_seed(1), torch.device("cpu"))
    assert 0.21 < float((some != 0.5).float().mean()) < 0.29


def test_rgb_share_weighs_each_samples_towers() -> None:
    torch.manual_seed(0)
    net = PoseNet(two_stream=True, width_mult=0.25)
    rgb_a, rgb_b = torch.rand(3, 3, 64, 64), torch.rand(3, 3, 64, 64)
    depth_a, depth_b = torch.rand(3, 1, 64, 64), torch.rand(3, 1, 64, 64)
    with torch.no_grad():
        towers = net.tower_predictions(rgb_a, rgb_b, depth_a, depth_b)
        shared = net(rgb_a, rgb_b, depth_a, depth_b, rgb_share=torch.tensor([1.0, 0.0, 0.5]))
    torch.testing.assert_close(shared[0], towers["rgb"][0])
    torch.testing.assert_close(shared[1], towers["depth"][1])
    torch.testing.assert_close(shared[2], 0.5 * (towers["rgb"][2] + towers["depth"][2]))
    with pytest.raises(ValueError, match="rgb_share"):
        PoseNet(two_stream=False, width_mult=0.25)(rgb_a, rgb_b, rgb_share=torch.ones(3))


def test_training_pairs_are_answered_by_the_drawn_tower_and_eval_pairs_by_the_mean() -> None:
    model = build_sfm_model(quiet_config("pose_net.solo_tower_probability=1.0"))
    rgb_a, rgb_b = torch.rand(6, 3, 32, 48), torch.rand(6, 3, 32, 48)
    disp_a, disp_b = torch.rand(6, 1, 32, 48), torch.rand(6, 1, 32, 48)
    with torch.no_grad():
        pair = (normalize_image(rgb_a), normalize_image(rgb_b))
        towers = model.pose_net.tower_predictions(
            *pair, model.depth_stream(disp_a), model.depth_stream(disp_b)
        )
        model.train()
        trained = model._pose_vec(rgb_a, rgb_b, disp_a, disp_b, torch.Generator().manual_seed(3))
        model.eval()
        evaluated = model._pose_vec(rgb_a, rgb_b, disp_a, disp_b, None)
    # Oracle: the shares the same generator draws, each sample's drawn tower alone.
    share = solo_tower_shares(6, 1.0, torch.Generator().manual_seed(3), torch.device("cpu"))
    expected = torch.where(share[:, None] == 1.0, towers["rgb"], towers["depth"])
    torch.testing.assert_close(trained, expected)
    torch.testing.assert_close(evaluated, 0.5 * (towers["rgb"] + towers["depth"]))


def test_solo_tower_needs_the_two_stream_mean() -> None:
    for overrides in (["pose_net.two_stream=false"], ["pose_net.fusion=concat"]):
        with pytest.raises(ValueError, match="solo_tower_probability needs"):
            load_config("cpu", overrides=["pose_net.solo_tower_probability=0.5", *overrides])
    with pytest.raises(ValueError, match=r"solo_tower_probability must be in \[0, 1\]"):
        load_config("cpu", overrides=["pose_net.solo_tower_probability=1.5"])
