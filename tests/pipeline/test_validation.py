"""Held-out validation: the metrics of ``validate`` on a tiny model, the pose metrics against the
straight-ahead baseline, and the mlflow sample panel (chaining: ``test_validation_chains.py``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pytest
import torch
from helpers import make_K, samples_of, smooth_texture, to_tensor, yawing_curve

from models.sfm import SfMModel
from pipeline.build import build_sfm_model
from pipeline.config import load_config
from pipeline.inference import predict_sequence
from pipeline.metrics import STRAIGHT_AHEAD_STEP
from pipeline.validation import (
    DEAD_LAYER_SHARE,
    DEPTH_VARIATION,
    FLAT_DEPTH_CV,
    LIVE_CHANNELS,
    colorize,
    inverse_depth_variation,
    pose_metrics,
    sample_panel,
    validate,
)

HEIGHT, WIDTH = 32, 48

# validate -----------------------------------------------------------------------------------


def tiny_model(*overrides: str) -> SfMModel:
    """The cpu preset's model at the test size and a quarter of its widths, seeded."""
    torch.manual_seed(0)
    sizes = [f"data.height={HEIGHT}", f"data.width={WIDTH}"]
    widths = ["depth_net.width_mult=0.25", "pose_net.width_mult=0.25"]
    return build_sfm_model(load_config("cpu", overrides=[*sizes, *widths, *overrides]))


@pytest.fixture(scope="module")
def model() -> SfMModel:
    return tiny_model()


def make_batch(
    size: int,
    *,
    seed: int,
    session: str = "s",
    targets: Sequence[int] | None = None,
    gt_poses: np.ndarray | None = None,
    depth_shape: tuple[int, int] | None = None,
) -> dict[str, Any]:
    """A ``collate_with_truth``-shaped batch of textured frames.

    ``targets`` index rows of ``gt_poses`` (poses None without it); depth GT (metres) of
    ``depth_shape`` when given, None otherwise.
    """
    rng = np.random.default_rng(seed)
    frames = [
        torch.cat(
            [
                to_tensor(smooth_texture(HEIGHT, WIDTH, seed=seed * 100 + 3 * i + k))
                for k in range(3)
            ]
        )
        for i in range(size)
    ]  # (3, 3, H, W) each: t-1, t, t+1
    targets = list(range(1, size + 1)) if targets is None else list(targets)
    poses = [None if gt_poses is None else gt_poses[t - 1 : t + 2].copy() for t in targets]
    depth_gt = [
        None if depth_shape is None else rng.uniform(2.0, 30.0, depth_shape).astype(np.float32)
        for _ in range(size)
    ]
    return {
        "rgb_tgt": torch.stack([f[1] for f in frames]),
        "rgb_ctx": torch.stack([f[[0, 2]] for f in frames]),
        "K": make_K(HEIGHT, WIDTH, batch=size),
        "key": [f"{session}/{t:06d}" for t in targets],
        "session": [session] * size,
        "frame_indices": [(t - 1, t, t + 1) for t in targets],
        "poses": poses,
        "depth_gt": depth_gt,
    }


STATIC_KEYS = {"val_static_t_share", "val_static_yaw_share", "val_stride2_step_ratio"}
TOWER_KEYS = {  # the cpu preset's two-stream mean: each tower's own answer
    f"val_{tower}_tower_{name}"
    for tower in ("rgb", "depth")
    for name in ("stride2_step_ratio", "static_t_share")
}
BASE_KEYS = {
    "val_loss", "val_photometric", "val_samples", DEPTH_VARIATION, *LIVE_CHANNELS.values(),
    *STATIC_KEYS, *TOWER_KEYS,
}  # fmt: skip
DEPTH_KEYS = {"val_abs_rel", "val_a1"}
ATE3_KEYS = {"val_ate3_mean", "val_ate3_std", "val_ate3_straight"}
ATE5_KEYS = {"val_ate5_mean", "val_ate5_std", "val_ate5_straight", "val_ate5_vs_straight"}
TURN_KEYS = {"val_yaw_corr", "val_yaw_gain"}  # from two samples with poses on
STRIDE_TRUTH = "val_stride2_step_ratio_true"  # with any sample with poses


def check_finite(metrics: dict[str, float]) -> None:
    for name, value in metrics.items():
        assert isinstance(value, float), name
        assert math.isfinite(value), name


def test_without_ground_truth_only_the_objective(model: SfMModel) -> None:
    model.train()
    metrics = validate(model, [make_batch(3, seed=1), make_batch(2, seed=2)])
    assert set(metrics) == BASE_KEYS
    assert metrics["val_samples"] == 5
    assert metrics["val_loss"] > 0 and metrics["val_photometric"] > 0
    check_finite(metrics)
    assert model.training


@pytest.mark.parametrize("two_stream", [True, False])
def test_static_pairs_are_each_frame_paired_with_itself(two_stream: bool) -> None:
    sfm = tiny_model(f"pose_net.two_stream={str(two_stream).lower()}").eval()
    batch = make_batch(3, seed=1)
    rgb, other = batch["rgb_tgt"], batch["rgb_ctx"][:, 1]
    with torch.no_grad():
        disp = sfm.depth_net(rgb)[0] if two_stream else None
        expected = sfm.predict_pose(rgb, rgb, disp, disp).double().numpy()
        moving = sfm.predict_pose(rgb, other, disp, sfm.depth_net(other)[0] if two_stream else None)
    with torch.no_grad():
        static = sfm.predict_static_pose(rgb).double().numpy()
    np.testing.assert_allclose(static, expected, atol=1e-6)
    # The static pair is a different input from the moving one: its answer differs too.
    assert not np.allclose(expected, moving.double().numpy(), atol=1e-6)
    metrics = validate(sfm, [batch])
    assert metrics["val_static_t_share"] > 0 and metrics["val_static_yaw_share"] > 0


def test_each_towers_own_answer_is_scored_and_a_constant_tower_reads_as_one() -> None:
    sfm = tiny_model().eval()
    with torch.no_grad():
        sfm.pose_net.depth_head.weight.zero_()  # the depth tower now answers one constant
        sfm.pose_net.depth_head.bias.copy_(torch.tensor([0.01, 0.0, -0.2, 0.0, 0.003, 0.0]))
    batches = [make_batch(3, seed=1), make_batch(2, seed=2)]
    metrics = validate(sfm, batches)
    assert metrics["val_depth_tower_stride2_step_ratio"] == pytest.approx(1.0, abs=1e-9)
    assert metrics["val_depth_tower_static_t_share"] == pytest.approx(1.0, abs=1e-9)
    # Oracle for the RGB tower: its own steps of (t-1, t+1) over those of (t-1, t).
    one, two = [], []
    with torch.no_grad():
        for batch in batches:
            prev, tgt, nxt = batch["rgb_ctx"][:, 0], batch["rgb_tgt"], batch["rgb_ctx"][:, 1]
            disp = {name: sfm.depth_net(x)[0] for name, x in [("p", prev), ("t", tgt), ("n", nxt)]}
            one.append(sfm.tower_pose_vecs(prev, tgt, disp["p"], disp["t"])["rgb"][:, :3])
            two.append(sfm.tower_pose_vecs(prev, nxt, disp["p"], disp["n"])["rgb"][:, :3])
    expected = float(torch.cat(two).norm(dim=-1).mean() / torch.cat(one).norm(dim=-1).mean())
    assert metrics["val_rgb_tower_stride2_step_ratio"] == pytest.approx(expected, rel=1e-5)
    assert abs(expected - 1.0) > 1e-3  # the oracle would tell a constant apart
    rgb_only = validate(tiny_model("pose_net.two_stream=false"), batches)
    assert not any("_tower_" in name for name in rgb_only)


def test_sequence_prediction_gives_the_static_pair_of_every_first_frame() -> None:
    sfm = tiny_model().eval()
    frames = [
        np.random.default_rng(i).random((HEIGHT, WIDTH, 3), dtype=np.float32) for i in range(5)
    ]
    plain = predict_sequence(sfm, frames, batch_size=2)
    assert plain.T_static is None
    both = predict_sequence(sfm, frames, batch_size=2, static_pairs=True)  # chunks 2, 2, 1
    np.testing.assert_array_equal(both.T_next_prev, plain.T_next_prev)
    assert both.T_static is not None and both.T_static.shape == (4, 4, 4)
    for i in range(4):
        with torch.no_grad():
            expected = sfm.predict_static_pose(torch.from_numpy(frames[i]).permute(2, 0, 1)[None])
        np.testing.assert_allclose(both.T_static[i], expected[0].double().numpy(), atol=1e-6)


@pytest.mark.parametrize("two_stream", [True, False])
def test_sequence_prediction_gives_every_pair_two_frames_apart(two_stream: bool) -> None:
    sfm = tiny_model(f"pose_net.two_stream={str(two_stream).lower()}").eval()
    frames = [
        np.random.default_rng(i).random((HEIGHT, WIDTH, 3), dtype=np.float32) for i in range(6)
    ]
    whole = predict_sequence(sfm, frames, batch_size=6)
    assert whole.T_skip is None
    for batch_size in (1, 2, 4):  # pairs across one and two chunk boundaries
        both = predict_sequence(sfm, frames, batch_size=batch_size, stride_pairs=True)
        np.testing.assert_allclose(both.T_next_prev, whole.T_next_prev, atol=1e-6)
        assert both.T_skip is not None and both.T_skip.shape == (4, 4, 4)
        for i in range(4):
            first, second = (torch.from_numpy(frames[j]).permute(2, 0, 1)[None] for j in (i, i + 2))
            with torch.no_grad():
                expected = sfm.predict_pose(
                    first, second, sfm.pose_disparity(first), sfm.pose_disparity(second)
                )
            np.testing.assert_allclose(both.T_skip[i], expected[0].double().numpy(), atol=1e-6)
    assert predict_sequence(sfm, frames[:2], stride_pairs=True).T_skip.shape == (0, 4, 4)


def test_inverse_depth_variation_is_scale_free_and_zero_for_a_flat_map() -> None:
    # A road seen from a car: inverse depth grows linearly from the horizon row down.
    rows = torch.linspace(0.1, 2.0, 40)
    road = 1.0 / rows[:, None].expand(40, 30)
    depth = torch.stack([road, torch.full((40, 30), 5.0), 7.0 * road])[:, None]  # (3, 1, H, W)
    variation = inverse_depth_variation(depth)
    expected = rows.numpy().std() / rows.numpy().mean()
    assert variation[0].item() == pytest.approx(expected, rel=1e-5)
    assert variation[1].item() == pytest.approx(0.0, abs=1e-6)
    assert variation[2].item() == pytest.approx(expected, rel=1e-5)  # monocular scale
    assert expected > FLAT_DEPTH_CV


def test_an_untrained_depth_net_reads_as_flat() -> None:
    # A freshly initialised DispNet without normalisation (the paper's) has its sigmoids near
    # 0.5 everywhere: the collapsed state. (GroupNorm, the cpu preset's, rescales every layer's
    # activations, so its untrained output already varies over the image.)
    untrained = tiny_model("depth_net.group_norm=false")
    metrics = validate(untrained, [make_batch(3, seed=1)])
    assert 0.0 <= metrics[DEPTH_VARIATION] < FLAT_DEPTH_CV


def test_live_channels_see_a_layer_die() -> None:
    sfm = tiny_model()
    healthy = validate(sfm, [make_batch(2, seed=1)])
    for key in LIVE_CHANNELS.values():
        assert DEAD_LAYER_SHARE < healthy[key] <= 1.0
    # Kill one deep encoder stage: a large negative bias after its GroupNorm turns every
    # ReLU of the stage off for every input, as the dead encoders of collapsed runs were.
    _, norm, relu = sfm.depth_net.encoder[4][1]
    assert isinstance(norm, torch.nn.GroupNorm) and isinstance(relu, torch.nn.ReLU)
    with torch.no_grad():
        norm.bias.fill_(-100.0)
    dead = validate(sfm, [make_batch(2, seed=1)])
    assert dead[LIVE_CHANNELS["depth_net"]] == 0.0
    assert dead[LIVE_CHANNELS["pose_net"]] == pytest.approx(healthy[LIVE_CHANNELS["pose_net"]])
    # The hooks are gone after validation: a plain forward pass records nothing more.
    assert not any(m._forward_hooks for m in sfm.modules())


def test_losses_are_sample_weighted_means_of_the_batches(model: SfMModel) -> None:
    first, second = make_batch(3, seed=1), make_batch(1, seed=2)
    both = validate(model, [first, second])
    one, two = validate(model, [first]), validate(model, [second])
    for name in ("val_loss", "val_photometric"):
        # Only the auto-mask's 1e-5 tie-break noise differs between the calls.
        assert both[name] == pytest.approx((3 * one[name] + two[name]) / 4, rel=1e-4)
    assert both["val_samples"] == 4


def test_depth_metrics_at_the_ground_truth_resolution(model: SfMModel) -> None:
    model.eval()
    # GT larger than the network's input and of another aspect: the prediction is resized.
    batches = [make_batch(2, seed=3, depth_shape=(40, 64)), make_batch(2, seed=4)]
    metrics = validate(model, batches)
    assert set(metrics) == BASE_KEYS | DEPTH_KEYS
    assert metrics["val_samples"] == 4
    assert metrics["val_abs_rel"] > 0
    assert 0 <= metrics["val_a1"] <= 1
    check_finite(metrics)
    assert not model.training


def test_three_frame_chain_gives_ate3_only(model: SfMModel) -> None:
    gt = yawing_curve(4)
    batch = make_batch(2, seed=5, targets=[1, 2], gt_poses=gt)  # frames 1, 2, 3
    metrics = validate(model, [batch])
    assert set(metrics) == BASE_KEYS | ATE3_KEYS | TURN_KEYS | {STRIDE_TRUTH}
    assert metrics["val_ate3_mean"] > 0 and metrics["val_ate3_std"] >= 0
    assert metrics["val_stride2_step_ratio"] > 0


def test_the_stride_ratio_truth_is_two_steps_over_one(model: SfMModel) -> None:
    straight = np.tile(np.eye(4), (4, 1, 1))
    straight[:, 2, 3] = [0.0, 1.0, 2.0, 3.5]  # steps 1, 1, 1.5
    batch = make_batch(2, seed=5, targets=[1, 2], gt_poses=straight)  # (0, 1, 2), (1, 2, 3)
    metrics = validate(model, [batch])
    assert metrics[STRIDE_TRUTH] == pytest.approx((2.0 + 2.5) / (1.0 + 1.0))
    assert math.isfinite(metrics["val_stride2_step_ratio"])
    check_finite(metrics)


def test_chain_across_batches_gives_ate5_and_ate3(model: SfMModel) -> None:
    gt = yawing_curve(8)
    # Targets 4, 2 | 1, 3 (shuffled across batches): one chain of frames 1..5; plus a lone
    # sample of another session and some samples with depth only.
    batches = [
        make_batch(2, seed=6, targets=[4, 2], gt_poses=gt, depth_shape=(HEIGHT, WIDTH)),
        make_batch(2, seed=7, targets=[1, 3], gt_poses=gt),
        make_batch(1, seed=8, session="other", targets=[5], gt_poses=gt),
        make_batch(3, seed=9, depth_shape=(24, 40)),
    ]
    metrics = validate(model, iter(batches))
    assert set(metrics) == BASE_KEYS | DEPTH_KEYS | ATE3_KEYS | ATE5_KEYS | TURN_KEYS | {
        STRIDE_TRUTH
    }
    assert metrics["val_samples"] == 8
    assert metrics["val_ate5_mean"] > 0 and metrics["val_ate3_mean"] > 0
    check_finite(metrics)


def test_training_flag_restored_when_a_batch_fails(model: SfMModel) -> None:
    def failing() -> Iterator[dict[str, Any]]:
        yield make_batch(1, seed=10)
        raise RuntimeError("shard read failed")

    model.train()
    with pytest.raises(RuntimeError, match="shard read failed"):
        validate(model, failing())
    assert model.training


def test_no_batches_is_an_error(model: SfMModel) -> None:
    model.train()
    with pytest.raises(ValueError, match="no samples"):
        validate(model, [])
    assert model.training


# sample_panel and colorize ------------------------------------------------------------------


def test_sample_panel_tiles(model: SfMModel) -> None:
    model.train()
    batch = make_batch(2, seed=11)
    panel = sample_panel(model, batch)
    assert model.training
    assert panel.dtype == np.uint8
    assert panel.shape == (HEIGHT, 4 * WIDTH, 3)
    tiles = np.split(panel, 4, axis=1)
    expected_target = (batch["rgb_tgt"][0].permute(1, 2, 0).numpy() * 255).round()
    np.testing.assert_array_equal(tiles[0], expected_target.astype(np.uint8))
    assert set(np.unique(tiles[3])) <= {0, 255}
    # A grey mask: the three channels agree.
    np.testing.assert_array_equal(tiles[3][..., 0], tiles[3][..., 1])
    np.testing.assert_array_equal(tiles[3][..., 0], tiles[3][..., 2])


def test_colorize_shape_and_order() -> None:
    values = np.tile(np.linspace(0.0, 1.0, 50), (20, 1))
    rgb = colorize(values)
    assert rgb.dtype == np.uint8 and rgb.shape == (20, 50, 3)
    # Below the 5th percentile everything saturates to the colormap's low end, above the
    # 95th to its high end (magma: dark to bright).
    np.testing.assert_array_equal(rgb[:, 0], rgb[:, 1])
    np.testing.assert_array_equal(rgb[:, -1], rgb[:, -2])
    assert rgb[0, -1].astype(int).sum() > rgb[0, 0].astype(int).sum()


@pytest.mark.filterwarnings("error")
def test_colorize_constant_input() -> None:
    rgb = colorize(np.full((6, 7), 3.5, np.float32))
    assert rgb.dtype == np.uint8 and rgb.shape == (6, 7, 3)
    assert (rgb == rgb[0, 0]).all()


def test_pose_metrics_put_the_straight_ahead_baseline_beside_the_model() -> None:
    """Exact motion scores 0 and beats the baseline; the baseline itself scores ratio 1; a
    pitching, climbing motion (the degenerate mode seen in a 6000-step run) scores above 1."""
    gt = yawing_curve(12, seed=3)
    sessions, indices, exact, poses = samples_of("a", gt, range(1, 11))
    perfect = pose_metrics(sessions, indices, exact, poses)
    assert set(perfect) == ATE5_KEYS | ATE3_KEYS | TURN_KEYS
    assert perfect["val_ate5_mean"] < 1e-9 and perfect["val_ate5_straight"] > 1e-3
    assert perfect["val_yaw_corr"] == pytest.approx(1.0)
    assert perfect["val_yaw_gain"] == pytest.approx(1.0)
    assert perfect["val_ate5_vs_straight"] < 1e-6
    straight = np.repeat(STRAIGHT_AHEAD_STEP[None], len(exact), axis=0)
    prior = pose_metrics(sessions, indices, straight, poses)
    assert prior["val_ate5_vs_straight"] == pytest.approx(1.0)
    assert prior["val_ate5_straight"] == perfect["val_ate5_straight"]
    assert prior["val_yaw_gain"] == 0.0  # a constant motion never turns
    # Every turn at half its size, on time: correlated 1, gain one half.
    half = exact.copy()
    for i, motion in enumerate(exact):
        angle = math.atan2(motion[0, 2], motion[2, 2])
        c, s = math.cos(-angle / 2), math.sin(-angle / 2)
        half[i, :3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ motion[:3, :3]
    halved = pose_metrics(sessions, indices, half, poses)
    assert halved["val_yaw_corr"] > 0.99
    assert halved["val_yaw_gain"] == pytest.approx(0.5, abs=0.02)
    pitching = straight.copy()
    c, s = math.cos(0.05), math.sin(0.05)  # 3 deg of pitch per frame, translation tilted
    pitching[:, :3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    pitching[:, 1, 3] = -0.6
    assert pose_metrics(sessions, indices, pitching, poses)["val_ate5_vs_straight"] > 2.0
