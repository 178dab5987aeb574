"""Held-out validation: chaining per-sample predictions into trajectories, the metrics of
``validate`` on a tiny model, and the mlflow sample panel.

Trajectories are hand-built (a yawing curve) or KITTI's real GT poses, so the exact motion
``T_next_cur = inv(T_world_{t+1}) T_world_t`` is known and the chained estimate must equal
GT expressed in its first frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pytest
import torch
from helpers import make_K, smooth_texture, to_tensor

from ingest import kitti_gt
from models.sfm import SfMModel
from pipeline.build import build_sfm_model
from pipeline.config import load_config
from pipeline.inference import predict_sequence
from pipeline.metrics import STRAIGHT_AHEAD_STEP
from pipeline.trajectory import read_trajectory
from pipeline.validation import (
    DEAD_LAYER_SHARE,
    DEPTH_VARIATION,
    FLAT_DEPTH_CV,
    LIVE_CHANNELS,
    ChainedTrajectory,
    chain_samples,
    colorize,
    inverse_depth_variation,
    pooled_snippet_ate,
    pose_metrics,
    sample_panel,
    validate,
)

HEIGHT, WIDTH = 32, 48

Samples = tuple[list[str], list[tuple[int, int, int]], np.ndarray, list[np.ndarray]]


def yawing_curve(num_frames: int, *, seed: int = 0) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses: forward along a curve, yawing about y, some bumps."""
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (num_frames, 1, 1))
    heading = np.cumsum(rng.uniform(-0.05, 0.05, num_frames))
    position = np.zeros(3)
    for i, angle in enumerate(heading):
        c, s = math.cos(angle), math.sin(angle)
        poses[i, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        position = position + rng.uniform(0.5, 1.5) * np.array([s, 0.0, c])
        position[1] = 0.05 * math.sin(0.3 * i)
        poses[i, :3, 3] = position
    return poses


def samples_of(
    session: str, gt: np.ndarray, targets: Sequence[int], frames: Sequence[int] | None = None
) -> Samples:
    """Per-sample records of ``targets`` (positions in ``gt``): exact predicted motion.

    ``frames`` are the frame indices of ``gt``'s rows (default 0..N-1; not contiguous after
    dedup).
    """
    frames = list(range(len(gt))) if frames is None else list(frames)
    sessions, indices, motions, poses = [], [], [], []
    for t in targets:
        sessions.append(session)
        indices.append((frames[t - 1], frames[t], frames[t + 1]))
        motions.append(np.linalg.inv(gt[t + 1]) @ gt[t])
        poses.append(gt[t - 1 : t + 2].copy())
    return sessions, indices, np.stack(motions), poses


def merged_shuffled(*parts: Samples, seed: int = 0) -> Samples:
    """Concatenate sample records of several sessions and shuffle their order."""
    sessions = [s for part in parts for s in part[0]]
    indices = [i for part in parts for i in part[1]]
    motions = np.concatenate([part[2] for part in parts])
    poses = [p for part in parts for p in part[3]]
    order = np.random.default_rng(seed).permutation(len(sessions))
    return (
        [sessions[i] for i in order],
        [indices[i] for i in order],
        motions[order],
        [poses[i] for i in order],
    )


def relative_to_first(poses: np.ndarray) -> np.ndarray:
    return np.linalg.inv(poses[0]) @ poses


def by_session(chains: list[ChainedTrajectory]) -> dict[str, list[ChainedTrajectory]]:
    out: dict[str, list[ChainedTrajectory]] = {}
    for chain in chains:
        out.setdefault(chain.session, []).append(chain)
    for session_chains in out.values():
        session_chains.sort(key=lambda c: c.gt[0, 2, 3])
    return out


# chain_samples ------------------------------------------------------------------------------


def test_contiguous_sessions_give_one_exact_chain_each() -> None:
    gt_a, gt_b = yawing_curve(12, seed=1), yawing_curve(9, seed=2)
    records = merged_shuffled(
        samples_of("a", gt_a, range(1, 11)), samples_of("b", gt_b, range(1, 8)), seed=3
    )
    chains = by_session(chain_samples(*records))
    assert sorted(chains) == ["a", "b"]
    assert [len(c) for c in chains.values()] == [1, 1]
    (chain_a,), (chain_b,) = chains["a"], chains["b"]
    # Targets 1..10 plus the last next frame 11: GT rows 1..11.
    np.testing.assert_array_equal(chain_a.gt, gt_a[1:12])
    np.testing.assert_array_equal(chain_b.gt, gt_b[1:9])
    for chain in (chain_a, chain_b):
        assert chain.est.shape == chain.gt.shape
        np.testing.assert_allclose(chain.est, relative_to_first(chain.gt), atol=1e-9)
    errors = pooled_snippet_ate([chain_a, chain_b], 5)
    # SfMLearner protocol: N - 4 full 5-frame snippets per chain (11 and 8 frames).
    assert len(errors) == (11 - 4) + (8 - 4)
    assert np.all(errors < 1e-9)


def test_a_missing_sample_splits_the_chain() -> None:
    gt = yawing_curve(14)
    targets = [t for t in range(1, 13) if t != 6]  # sample with target 6 is not in the pass
    chains = chain_samples(*merged_shuffled(samples_of("a", gt, targets), seed=4))
    assert len(chains) == 2
    first, second = sorted(chains, key=lambda c: c.gt[0, 2, 3])
    # Targets 1..5 end at 5's next frame (6); the motion 6 -> 7 is unknown, so the second
    # chain starts at target 7 and ends at 12's next frame (13).
    np.testing.assert_array_equal(first.gt, gt[1:7])
    np.testing.assert_array_equal(second.gt, gt[7:14])
    for chain in chains:
        np.testing.assert_allclose(chain.est, relative_to_first(chain.gt), atol=1e-9)
    assert len(pooled_snippet_ate(chains, 5)) == (6 - 4) + (7 - 4)
    assert len(pooled_snippet_ate(chains, 3)) == (6 - 2) + (7 - 2)


def test_non_contiguous_frame_indices_still_chain() -> None:
    # After dedup a session's kept frames skip indices; a sample's next frame is what links.
    gt = yawing_curve(8)
    frames = [0, 2, 3, 7, 8, 10, 11, 15]
    chains = chain_samples(*merged_shuffled(samples_of("a", gt, range(1, 7), frames), seed=5))
    assert len(chains) == 1
    np.testing.assert_array_equal(chains[0].gt, gt[1:8])
    np.testing.assert_allclose(chains[0].est, relative_to_first(gt[1:8]), atol=1e-9)


def test_same_frame_indices_in_two_sessions_do_not_mix() -> None:
    gt_a, gt_b = yawing_curve(7, seed=6), yawing_curve(7, seed=7)
    records = merged_shuffled(
        samples_of("drive_a", gt_a, range(1, 6)), samples_of("drive_b", gt_b, range(1, 6))
    )
    chains = by_session(chain_samples(*records))
    np.testing.assert_array_equal(chains["drive_a"][0].gt, gt_a[1:7])
    np.testing.assert_array_equal(chains["drive_b"][0].gt, gt_b[1:7])


def test_real_kitti_poses_chain_exactly() -> None:
    gt = read_trajectory(kitti_gt.pose_file("00")).poses[:60]
    records = merged_shuffled(
        samples_of("00", gt[:30], range(1, 29)), samples_of("00b", gt[30:], range(1, 29))
    )
    chains = chain_samples(*records)
    assert len(chains) == 2
    for chain in chains:
        assert len(chain.gt) == 29
        np.testing.assert_allclose(chain.est, relative_to_first(chain.gt), atol=1e-9)
    errors = pooled_snippet_ate(chains, 5)
    assert len(errors) == 2 * (29 - 4)
    assert np.all(errors < 1e-9)


def test_scaled_translations_are_aligned_per_snippet_but_noise_is_not() -> None:
    gt = yawing_curve(20, seed=8)
    sessions, indices, exact, poses = samples_of("a", gt, range(1, 19))
    scaled = exact.copy()
    scaled[:, :3, 3] *= 0.23  # monocular: the pose net's scale is arbitrary
    chains = chain_samples(sessions, indices, scaled, poses)
    (chain,) = chains
    # Scaling every step's translation scales the chained positions: est = 0.23 * GT's.
    np.testing.assert_allclose(
        chain.est[:, :3, 3], 0.23 * relative_to_first(chain.gt)[:, :3, 3], atol=1e-9
    )
    for num_frames in (5, 3):
        errors = pooled_snippet_ate(chains, num_frames)
        assert len(errors) == len(chain.gt) - num_frames + 1
        assert np.all(errors < 1e-9)

    noisy = scaled.copy()
    noisy[:, :3, 3] += np.random.default_rng(9).normal(scale=0.05, size=(len(noisy), 3))
    errors = pooled_snippet_ate(chain_samples(sessions, indices, noisy, poses), 5)
    assert len(errors) == len(chain.gt) - 4
    assert np.all(errors > 1e-4)


def test_chains_shorter_than_the_snippet_are_skipped() -> None:
    gt = yawing_curve(16, seed=10)
    # Targets 1..2 (3 frames), then 5..13 (10 frames): the gap at 3..4 splits them.
    chains = chain_samples(*samples_of("a", gt, [1, 2, *range(5, 14)]))
    assert sorted(len(c.gt) for c in chains) == [3, 10]
    assert len(pooled_snippet_ate(chains, 5)) == 10 - 4
    assert len(pooled_snippet_ate(chains, 3)) == (3 - 2) + (10 - 2)
    short = [c for c in chains if len(c.gt) == 3]
    errors = pooled_snippet_ate(short, 5)
    assert errors.shape == (0,)
    assert pooled_snippet_ate([], 5).shape == (0,)


def test_a_single_sample_is_a_two_frame_chain() -> None:
    gt = yawing_curve(3)
    (chain,) = chain_samples(*samples_of("a", gt, [1]))
    np.testing.assert_array_equal(chain.gt, gt[1:3])
    np.testing.assert_allclose(chain.est, relative_to_first(gt[1:3]), atol=1e-12)
    assert pooled_snippet_ate([chain], 3).shape == (0,)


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
BASE_KEYS = {
    "val_loss", "val_photometric", "val_samples", DEPTH_VARIATION, *LIVE_CHANNELS.values(),
    *STATIC_KEYS,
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
