"""Held-out validation: chaining per-sample predictions into trajectories.

Trajectories are hand-built (a yawing curve) or KITTI's real GT poses, so the exact motion
``T_next_cur = inv(T_world_{t+1}) T_world_t`` is known and the chained estimate must equal
GT expressed in its first frame.
"""

from __future__ import annotations

import numpy as np
from helpers import Samples, samples_of, yawing_curve

from ingest import kitti_gt
from pipeline.trajectory import read_trajectory
from pipeline.validation import ChainedTrajectory, chain_samples, pooled_snippet_ate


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
