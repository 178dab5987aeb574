"""Training progress without Ray: the board's bookkeeping (``ProgressBoard`` used as a plain
object, not as an actor), the progress line and its duration format.

``ProgressPrinter`` polls a Ray actor handle and is left to the Ray tests.
"""

from __future__ import annotations

import pytest

from pipeline import progress
from pipeline.progress import BoardState, ProgressBoard, format_duration, progress_line
from pipeline.validation import (
    DEAD_LAYER_SHARE,
    DEPTH_VARIATION,
    FLAT_DEPTH_CV,
    IMAGE_READER_SHARE,
    LIVE_CHANNELS,
    STATIC_T_SHARE,
    VS_STRAIGHT,
)


@pytest.mark.parametrize(
    ("seconds", "text"),
    [
        (0, "0s"),
        (5, "5s"),
        (59.4, "59s"),
        (59.6, "1m00s"),
        (65, "1m05s"),
        (3599, "59m59s"),
        (3600, "1h00m"),
        (3700, "1h01m"),
        (90061, "25h01m"),
        (-3, "0s"),
    ],
)
def test_format_duration(seconds: float, text: str) -> None:
    assert format_duration(seconds) == text


def test_join_records_ranks_and_counts_attempts() -> None:
    board = ProgressBoard()
    assert board.join(rank=0, pid=100, start_step=0, total_steps=10) == 1
    assert board.join(rank=1, pid=101, start_step=0, total_steps=10) == 1
    state = board.snapshot()
    assert state.attempts == 1 and state.total_steps == 10
    assert {rank: (s.pid, s.attempt, s.step) for rank, s in state.ranks.items()} == {
        0: (100, 1, 0),
        1: (101, 1, 0),
    }
    assert not any(s.finished for s in state.ranks.values())
    assert state.updated_s > 0

    # A restart: the new worker group resumes from a checkpoint with new processes.
    board.post(rank=0, step=4, loss=0.5, samples_per_s=8.0)
    assert board.join(rank=0, pid=200, start_step=3, total_steps=10) == 2
    assert board.join(rank=1, pid=201, start_step=3, total_steps=10) == 2
    state = board.snapshot()
    assert state.attempts == 2
    assert {rank: (s.pid, s.attempt, s.step) for rank, s in state.ranks.items()} == {
        0: (200, 2, 3),
        1: (201, 2, 3),
    }


def test_attempts_do_not_depend_on_the_join_order() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=100, start_step=0, total_steps=10)
    board.join(rank=1, pid=101, start_step=0, total_steps=10)
    # The restarted group's rank 1 joins before its rank 0: both are still attempt 2.
    assert board.join(rank=1, pid=201, start_step=5, total_steps=10) == 2
    assert board.snapshot().attempts == 2
    assert board.join(rank=0, pid=200, start_step=5, total_steps=10) == 2
    state = board.snapshot()
    assert state.attempts == 2
    assert {rank: (s.pid, s.attempt) for rank, s in state.ranks.items()} == {
        0: (200, 2),
        1: (201, 2),
    }
    assert state.joins == [(1, 0, 0), (1, 1, 0), (2, 1, 5), (2, 0, 5)]


def test_post_updates_steps_and_rank_zero_numbers() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=10)
    board.join(rank=1, pid=2, start_step=0, total_steps=10)
    board.post(rank=0, step=3, loss=0.25, samples_per_s=12.5)
    board.post(rank=1, step=2)
    state = board.snapshot()
    assert state.ranks[0].step == 3 and state.ranks[1].step == 2
    assert state.loss == 0.25 and state.samples_per_s == 12.5

    # Posts without numbers keep the last ones.
    board.post(rank=1, step=3)
    assert board.snapshot().loss == 0.25 and board.snapshot().samples_per_s == 12.5

    board.post(rank=0, step=10, loss=0.125, finished=True)
    board.post(rank=1, step=10, finished=True)
    state = board.snapshot()
    assert all(s.finished and s.step == 10 for s in state.ranks.values())
    assert state.loss == 0.125 and state.samples_per_s == 12.5


def test_post_from_a_rank_that_never_joined() -> None:
    board = ProgressBoard()
    board.post(rank=3, step=5, loss=1.0)
    state = board.snapshot()
    assert state.ranks == {} and state.loss == 1.0


def test_progress_line_waits_for_workers() -> None:
    assert "waiting" in progress_line(BoardState(), batch_size=4)
    assert "waiting" in progress_line(ProgressBoard().snapshot(), batch_size=4)


def test_progress_line_step_loss_rate_and_eta() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=10)
    board.join(rank=1, pid=2, start_step=0, total_steps=10)
    assert progress_line(board.snapshot(), batch_size=20) == "step 0/10"

    board.post(rank=0, step=3, loss=0.07125, samples_per_s=2.0)
    board.post(rank=1, step=2)  # rank 0's step is the one shown
    line = progress_line(board.snapshot(), batch_size=20)
    # ETA: (10 - 3) steps * 20 samples / 2 samples/s = 70 s.
    assert line == "step 3/10  loss 0.0712  2.0 samples/s  ETA 1m10s"
    assert "restart" not in line


def test_the_eta_follows_rank_0s_wall_time_once_it_has_two_posts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    clock = iter([100.0, 100.0, 160.0])  # join, first post, second post
    monkeypatch.setattr(progress.time, "time", lambda: next(clock))
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=100)
    board.post(rank=0, step=10, loss=0.5, samples_per_s=20.0)
    # One post: the steps' own rate, (100 - 10) steps * 4 samples / 20 samples/s = 18 s.
    assert progress_line(board.snapshot(), batch_size=4).endswith("ETA 18s")
    # Ten steps took 60 s of wall time (a validation among them): 6 s a step from now on.
    board.post(rank=0, step=20, loss=0.4, samples_per_s=20.0)
    assert board.snapshot().wall_s_per_step == pytest.approx(6.0)
    assert progress_line(board.snapshot(), batch_size=4) == (
        "step 20/100  loss 0.4000  20.0 samples/s  ETA 8m00s"
    )


def test_a_restart_drops_the_wall_rate_of_the_attempt_before() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=100)
    board.post(rank=0, step=10, samples_per_s=20.0)
    board.post(rank=1, step=10)  # only rank 0's posts time the run
    assert board.snapshot().wall_s_per_step is None
    board.post(rank=0, step=20, samples_per_s=20.0)
    assert board.snapshot().wall_s_per_step is not None
    board.join(rank=0, pid=2, start_step=15, total_steps=100)
    state = board.snapshot()
    assert state.wall_s_per_step is None and state.rate_anchor is None
    # Back to the steps' own rate: (100 - 15) * 4 / 20 = 17 s.
    assert progress_line(state, batch_size=4).endswith("ETA 17s  (restart 1)")


def test_progress_line_without_throughput_has_no_eta() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=10)
    board.post(rank=0, step=1, loss=0.5, samples_per_s=0.0)
    line = progress_line(board.snapshot(), batch_size=4)
    assert line == "step 1/10  loss 0.5000"


def test_progress_line_falls_back_to_another_rank() -> None:
    board = ProgressBoard()
    board.join(rank=1, pid=2, start_step=4, total_steps=9)
    assert progress_line(board.snapshot(), batch_size=4) == "step 4/9"


def test_progress_line_shows_restarts() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=100)
    board.post(rank=0, step=40, loss=0.1, samples_per_s=10.0)
    board.join(rank=0, pid=2, start_step=30, total_steps=100)
    line = progress_line(board.snapshot(), batch_size=5)
    # (100 - 30) * 5 / 10 = 35 s from the resumed step.
    assert line == "step 30/100  loss 0.1000  10.0 samples/s  ETA 35s  (restart 1)"
    board.join(rank=0, pid=3, start_step=30, total_steps=100)
    assert progress_line(board.snapshot(), batch_size=5).endswith("(restart 2)")


def test_progress_line_shows_the_latest_validation_against_straight_ahead() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=10)
    board.post(rank=0, step=5, loss=0.5)
    board.post_validation({"val_loss": 0.0652, "val_photometric": 0.06})  # no GT poses
    assert (
        progress_line(board.snapshot(), batch_size=4) == "step 5/10  loss 0.5000  val loss 0.0652"
    )

    board.post_validation({"val_loss": 0.0601, VS_STRAIGHT: 0.8712})
    line = progress_line(board.snapshot(), batch_size=4)
    assert line.endswith("val loss 0.0601  ATE5 0.87x straight-ahead")
    # Worse than the trivial prior: the line says so (a degenerate run's loss looks normal).
    board.post_validation({"val_loss": 0.0599, VS_STRAIGHT: 1.84})
    line = progress_line(board.snapshot(), batch_size=4)
    assert line.endswith("ATE5 1.84x straight-ahead: WORSE than a constant step")


def test_progress_line_flags_a_flat_depth_map() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=10)
    board.post(rank=0, step=5, loss=0.5)
    board.post_validation({"val_loss": 0.06, DEPTH_VARIATION: 1.02})  # a learned depth map
    assert progress_line(board.snapshot(), batch_size=4).endswith("val loss 0.0600")
    board.post_validation({"val_loss": 0.06, DEPTH_VARIATION: FLAT_DEPTH_CV - 0.13})
    line = progress_line(board.snapshot(), batch_size=4)
    assert line.endswith("val loss 0.0600  depth FLAT (variation 0.07)")


def test_progress_line_flags_a_network_with_a_dead_layer() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=10)
    board.post(rank=0, step=5, loss=0.5)
    alive = dict.fromkeys(LIVE_CHANNELS.values(), 0.9)
    board.post_validation({"val_loss": 0.06, **alive})
    assert progress_line(board.snapshot(), batch_size=4).endswith("val loss 0.0600")
    dead = alive | {LIVE_CHANNELS["depth_net"]: 0.02}
    assert DEAD_LAYER_SHARE > 0.02
    board.post_validation({"val_loss": 0.06, **dead})
    line = progress_line(board.snapshot(), batch_size=4)
    assert line.endswith("val loss 0.0600  depth_net layer DEAD (2% of its channels fire)")


def test_progress_line_flags_a_pose_net_that_reads_single_images() -> None:
    board = ProgressBoard()
    board.join(rank=0, pid=1, start_step=0, total_steps=10)
    board.post(rank=0, step=5, loss=0.5)
    board.post_validation({"val_loss": 0.06, STATIC_T_SHARE: 0.2})  # it measures motion
    assert progress_line(board.snapshot(), batch_size=4).endswith("val loss 0.0600")
    assert IMAGE_READER_SHARE < 0.99
    board.post_validation({"val_loss": 0.06, STATIC_T_SHARE: 0.99})
    line = progress_line(board.snapshot(), batch_size=4)
    assert line.endswith("val loss 0.0600  pose from single images (static share 0.99)")


def test_the_first_collapse_report_is_kept() -> None:
    board = ProgressBoard()
    assert board.snapshot().collapse is None
    board.post_collapse(rank=1, message="step 7: loss nan and gradient norm nan ...")
    board.post_collapse(rank=0, message="step 7: the same, seen by rank 0")
    assert board.snapshot().collapse == "rank 1: step 7: loss nan and gradient norm nan ..."
