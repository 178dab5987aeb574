"""The supervised tower probe's targets and scoring: an oracle that compares its frames scores
static share 0 and the true stride-2 ratio, a reader of the first image alone 1 and 1."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from helpers import bending_world
from torch import nn

from models.depth_net import INPUT_MEAN, INPUT_STD
from models.geometry import invert_transform, mirror_pose_vec, pose_vec_to_transform
from models.pose_net import PoseNet
from pipeline.benchmarks.objective_scan import SKY_DEPTH_M
from pipeline.benchmarks.probe import World
from pipeline.benchmarks.tower_probe import (
    TRANSLATION_UNIT_M,
    BothTowers,
    DepthTowerAlone,
    combined_worlds,
    depth_maps,
    depth_worlds,
    draw_pair,
    draw_pairs,
    evaluate,
    photometric_loss,
    true_motions,
)
from pipeline.config import load_config

FRAMES = 40


def turning_world() -> World:
    """A camera driving forward (+z) at a varying speed and turning one way about y by a
    varying angle; frame i's pixels
    all hold the value i, so a test net can read which frame it was given."""
    poses, pose = [], np.eye(4)
    for i in range(FRAMES):
        poses.append(pose.copy())
        yaw, step = 0.02 + 0.01 * np.sin(i / 5.0), 0.8 + 0.3 * np.sin(i / 7.0)
        c, s = np.cos(yaw), np.sin(yaw)
        move = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, step], [0, 0, 0, 1.0]])
        pose = pose @ move  # T_world_cam of the next frame
    frames = np.repeat(np.arange(FRAMES, dtype=np.uint8)[:, None, None, None], 16, 1)
    frames = np.repeat(np.repeat(frames, 16, 2), 3, 3)
    return World(frames, [], np.zeros((FRAMES, 16, 16), np.float32), np.stack(poses),
                 np.eye(3, dtype=np.float32))  # fmt: skip


class FrameIndexNet(nn.Module):
    """Reads the frame indices off the images and answers from the world's true poses: the
    true motion (``compare``) or the motion to the next frame whatever the second is."""

    def __init__(self, world: World, compare: bool) -> None:
        super().__init__()
        self.world, self.compare = world, compare

    def forward(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        def index(x: torch.Tensor) -> np.ndarray:
            value = x[:, 0, 0, 0] * INPUT_STD + INPUT_MEAN
            return torch.round(value * 255).long().numpy()

        i, j = index(first), index(second)
        k = j - i if self.compare else np.ones_like(i)
        return torch.from_numpy(true_motions(self.world, i, k))


def test_targets_are_the_motion_from_the_first_camera_into_the_second() -> None:
    world = turning_world()
    vec = torch.from_numpy(true_motions(world, np.array([3, 10]), np.array([1, 2]))).double()
    vec[:, :3] *= TRANSLATION_UNIT_M
    poses = torch.from_numpy(world.poses)
    for row, (t, k) in enumerate(((3, 1), (10, 2))):
        want = invert_transform(poses[t + k][None]) @ poses[t][None]  # T_second_first
        torch.testing.assert_close(pose_vec_to_transform(vec[row : row + 1]), want, atol=1e-6,
                                   rtol=0)  # fmt: skip
    assert vec[0, 2] < 0  # driving forward: the first camera's points move towards -z


def test_mirrored_pairs_get_the_mirrored_motion() -> None:
    world = turning_world()
    pairs = draw_pairs([world], 64, np.random.default_rng(0))
    first, target = pairs.first, pairs.target
    assert first.shape == (64, 3, 16, 16) and target.shape == (64, 6)
    # The images are constant, so a flip does not show; the yaw's sign does: the world turns
    # one way only, so the other sign comes from the mirrored samples (about half of them).
    unmirrored = true_motions(world, np.arange(FRAMES - 2), np.ones(FRAMES - 2, int))
    assert (unmirrored[:, 4] > 0).all() or (unmirrored[:, 4] < 0).all()
    share = float((np.sign(target[:, 4].numpy()) != np.sign(unmirrored[0, 4])).mean())
    assert 0.3 < share < 0.7


def test_a_comparing_oracle_and_a_first_image_reader_score_apart() -> None:
    world = turning_world()
    oracle = evaluate(FrameIndexNet(world, compare=True), [world])
    assert oracle["static_t_share"] < 1e-6
    assert abs(oracle["stride2_step_ratio"] - oracle["stride2_step_ratio_true"]) < 1e-6
    assert oracle["yaw_corr"] > 0.999 and abs(oracle["yaw_gain"] - 1) < 1e-3
    reader = evaluate(FrameIndexNet(world, compare=False), [world])
    assert abs(reader["static_t_share"] - 1) < 1e-6
    assert abs(reader["stride2_step_ratio"] - 1) < 1e-6


def test_the_depth_stream_world_carries_normalised_inverse_depth() -> None:
    world = turning_world()
    depth = np.full((FRAMES, 16, 16), 10.0, np.float32)
    depth[:, :8] = 5.0  # a nearer lower half ...
    depth[:, 0] = 0.0  # ... and the sky in the top row, at SKY_DEPTH_M
    world = World(world.frames, [], depth, world.poses, world.K)
    (maps,) = depth_worlds([world], "truth", load_config("cpu"))
    assert maps.frames.shape == (FRAMES, 16, 16, 1) and maps.frames.dtype == np.float32
    inv = np.where(depth == 0, 1 / SKY_DEPTH_M, 1 / np.where(depth == 0, 1, depth))
    expected = inv / inv.mean(axis=(1, 2), keepdims=True)  # oracle: over its image mean
    np.testing.assert_allclose(maps.frames[..., 0], expected, rtol=1e-5)
    np.testing.assert_array_equal(maps.poses, world.poses)
    with pytest.raises(ValueError, match="normalised inverse depth"):
        depth_worlds(
            [world], "truth", load_config("cpu", overrides=["pose_net.depth_input=sigmoid"])
        )


def test_the_depth_tower_alone_is_the_two_stream_nets_depth_prediction() -> None:
    torch.manual_seed(0)
    net = PoseNet(two_stream=True, width_mult=0.25)
    alone = DepthTowerAlone(net)
    world = turning_world()
    maps = World(np.random.default_rng(0).random((FRAMES, 16, 16, 1), dtype=np.float32), [],
                 world.depth, world.poses, world.K)  # fmt: skip
    pairs = draw_pairs([maps], 8, np.random.default_rng(1), to_input=depth_maps)
    first, second, target = pairs.first, pairs.second, pairs.target
    assert first.shape == (8, 1, 16, 16) and target.shape == (8, 6)
    with torch.no_grad():
        rgb = torch.zeros(8, 3, 16, 16)
        towers = net.tower_predictions(rgb, rgb, first, second)
        torch.testing.assert_close(alone(first, second), towers["depth"])
    alone(first, second).sum().backward()
    assert all(p.grad is None for p in net.rgb_tower.parameters())
    assert all(p.grad is not None for p in net.depth_tower.parameters())


def test_training_pairs_take_their_strides_from_the_given_set() -> None:
    world = turning_world()
    rng = np.random.default_rng(2)
    drawn = {draw_pair([world], rng, strides=(1, 3))[2] for _ in range(200)}
    assert drawn == {1, 3}
    # The targets follow: the pair k frames apart is the k-step motion (forward -k steps).
    target = draw_pairs([world], 64, np.random.default_rng(3), strides=(4,)).target
    assert (target[:, 2] < -3 * 0.5 / TRANSLATION_UNIT_M).all()


def subset(pairs, keep: torch.Tensor):
    """The pairs of a batch where ``keep`` (B,) bool holds."""
    fields = {name: getattr(pairs, name)[keep] for name in pairs.__dataclass_fields__}
    return type(pairs)(**fields)


def test_the_photometric_objective_is_lowest_at_the_true_motion_mirrored_pairs_too() -> None:
    pairs = draw_pairs([bending_world()], 24, np.random.default_rng(4), strides=(1,))
    mirrored = pairs.mirrored
    assert 0 < int(mirrored.sum()) < 24
    loss = lambda batch, answer: float(photometric_loss(answer, batch, 0.85, True))  # noqa: E731
    at_truth = loss(pairs, pairs.target)
    for scale in (0.5, 2.0):
        longer = pairs.target.clone()
        longer[:, :3] *= scale
        assert loss(pairs, longer) > at_truth
    no_turn = pairs.target.clone()
    no_turn[:, 4] = 0.0
    assert loss(pairs, no_turn) > at_truth
    # The mirrored pairs are scored with mirrored images, depth and intrinsics: their own
    # (mirrored) motion fits them, the unmirrored one, turning the other way, does not.
    flipped = subset(pairs, mirrored)
    assert loss(flipped, flipped.target) < loss(flipped, mirror_pose_vec(flipped.target))
    # Oracle: the mirror of a pair (images, depth, cx -> W - 1 - cx, motion) costs what the
    # pair costs, up to resampling.
    K = pairs.K.clone()
    K[:, 0, 2] = 63 - K[:, 0, 2]
    mirror = dataclasses.replace(
        pairs, rgb_first=pairs.rgb_first.flip(-1), rgb_second=pairs.rgb_second.flip(-1),
        depth_first=pairs.depth_first.flip(-1), K=K,
    )  # fmt: skip
    assert loss(mirror, mirror_pose_vec(pairs.target)) == pytest.approx(at_truth, rel=0.02)


def test_a_mirrored_pair_has_its_images_depth_and_intrinsics_mirrored_together() -> None:
    world = turning_world()
    ramp = np.arange(16, dtype=np.float32)  # both grow to the right in the unmirrored frames
    frames = np.broadcast_to((ramp * 10).astype(np.uint8)[None, None, :, None], (FRAMES, 16, 16, 3))
    K = np.array([[10.0, 0, 3.0], [0, 10.0, 8.0], [0, 0, 1]], np.float32)  # cx off the middle
    world = World(frames.copy(), [], np.broadcast_to(5 + ramp, (FRAMES, 16, 16)).copy(),
                  world.poses, K)  # fmt: skip
    pairs = draw_pairs([world], 32, np.random.default_rng(5))
    assert 0 < int(pairs.mirrored.sum()) < 32
    for x in (pairs.first, pairs.second, pairs.rgb_first, pairs.rgb_second, pairs.depth_first):
        rightward = x[..., -1] > x[..., 0]  # (B, C, H)
        assert (rightward.flatten(1).all(1) == ~pairs.mirrored).all()
    cx = torch.where(pairs.mirrored, torch.tensor(12.0), torch.tensor(3.0))
    torch.testing.assert_close(pairs.K[:, 0, 2], cx)


def test_both_towers_train_on_the_images_and_the_depth_inputs_together() -> None:
    torch.manual_seed(0)
    net = PoseNet(two_stream=True, width_mult=0.25)
    world = turning_world()
    rng = np.random.default_rng(0)
    maps = World(rng.random((FRAMES, 16, 16, 1), dtype=np.float32), [], world.depth,
                 world.poses, world.K)  # fmt: skip
    (both,) = combined_worlds([world], [maps])
    assert both.frames.shape == (FRAMES, 16, 16, 4)
    pairs = draw_pairs([both], 8, np.random.default_rng(1), to_input=depth_maps,
                       rgb_worlds=[world])  # fmt: skip
    with torch.no_grad():
        fused = BothTowers(net)(pairs.first, pairs.second)
        rgb = BothTowers(net, "rgb")(pairs.first, pairs.second)
        depth = BothTowers(net, "depth")(pairs.first, pairs.second)
        torch.testing.assert_close(fused, 0.5 * (rgb + depth))  # the mean fusion
        # The depth tower sees the depth channel: the same as the depth tower alone on it.
        alone = DepthTowerAlone(net)(pairs.first[:, 3:], pairs.second[:, 3:])
        torch.testing.assert_close(depth, alone)
    # The image channels are the network-normalised frames, mirrored as the loss's images.
    torch.testing.assert_close(pairs.first[:, :3] * INPUT_STD + INPUT_MEAN, pairs.rgb_first)
