"""Training progress, from the workers to one line on the driver.

Every rank posts ``(step, pid, attempt)`` to a small Ray actor, the :class:`ProgressBoard`,
and rank 0 adds the latest loss and throughput; the driver polls the board from a thread and
prints one line (``step 120/400  loss 0.0712  41.3 samples/s  ETA 6m47s``) instead of a wall of
worker logs. The rate is the training steps' own; the ETA is rank 0's wall time per step
since its first post, validation and checkpoints included. After a validation the line also
shows its loss and, with ground-truth poses in the shards, the pose net's 5-frame ATE as a
multiple of a constant straight-ahead step's
(``val loss 0.0652  ATE5 1.84x straight-ahead: WORSE than a constant step``), and flags a
depth map gone flat (``depth FLAT (variation 0.07)``, ``pipeline.validation.FLAT_DEPTH_CV``)
and a network with a dead layer (``depth_net layer DEAD (2% of its channels fire)``,
``pipeline.validation.DEAD_LAYER_SHARE``):
a run gone degenerate while its training loss looks normal then shows on the terminal, not
only in mlflow. The board also tells the driver (and tests) where every rank is: its process
id, how many worker-group attempts there were (a restart after a failure is a new attempt),
and the step each rank finished at.

Posting is fire-and-forget (``.remote()`` without ``ray.get``), so a slow driver never slows
training down.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

import ray

from pipeline.validation import (
    DEAD_LAYER_SHARE,
    DEPTH_VARIATION,
    FLAT_DEPTH_CV,
    IMAGE_READER_SHARE,
    LIVE_CHANNELS,
    STATIC_T_SHARE,
    VS_STRAIGHT,
)

POLL_INTERVAL_S = 2.0
# Without a terminal (CI logs, `ray job logs`), print a fresh line at most this often.
PLAIN_LINE_INTERVAL_S = 30.0


@dataclass
class RankStatus:
    pid: int
    attempt: int
    step: int = 0
    finished: bool = False


@dataclass
class BoardState:
    """What the driver reads: per-rank status and rank 0's latest numbers."""

    total_steps: int = 0
    ranks: dict[int, RankStatus] = field(default_factory=dict)
    attempts: int = 0
    joins: list[tuple[int, int, int]] = field(default_factory=list)  # (attempt, rank, start step)
    loss: float | None = None
    samples_per_s: float | None = None
    updated_s: float = 0.0
    validation: dict[str, float] = field(default_factory=dict)  # rank 0's latest
    collapse: str | None = None  # why training stopped, if a rank's CollapseWatch fired
    # Rank 0's wall seconds per step since its first post of this attempt: unlike
    # ``samples_per_s`` (the steps alone), it counts validation, checkpoints and logging.
    wall_s_per_step: float | None = None
    rate_anchor: tuple[float, int] | None = None  # (time, step) of that first post


class ProgressBoard:
    """Actor body (see :func:`start_board`): workers write, the driver reads."""

    def __init__(self) -> None:
        self.state = BoardState()

    def join(self, rank: int, pid: int, start_step: int, total_steps: int) -> int:
        """A rank starts (first start or restart); returns its attempt number (1-based).

        Counted per rank, so the order in which ranks of a new worker group join is moot.
        """
        attempt = 1 + sum(1 for _, joined, _ in self.state.joins if joined == rank)
        self.state.attempts = max(self.state.attempts, attempt)
        self.state.total_steps = total_steps
        self.state.ranks[rank] = RankStatus(pid=pid, attempt=attempt, step=start_step)
        if rank == 0:  # a new attempt: the time lost restarting is no training rate
            self.state.rate_anchor, self.state.wall_s_per_step = None, None
        self.state.joins.append((attempt, rank, start_step))
        self.state.updated_s = time.time()
        return attempt

    def post(
        self,
        rank: int,
        step: int,
        loss: float | None = None,
        samples_per_s: float | None = None,
        finished: bool = False,
    ) -> None:
        now = time.time()
        status = self.state.ranks.get(rank)
        if status is not None:
            status.step, status.finished = step, finished
        if rank == 0:
            anchor = self.state.rate_anchor
            if anchor is None:
                self.state.rate_anchor = (now, step)
            elif step > anchor[1]:
                self.state.wall_s_per_step = (now - anchor[0]) / (step - anchor[1])
        if loss is not None:
            self.state.loss = loss
        if samples_per_s is not None:
            self.state.samples_per_s = samples_per_s
        self.state.updated_s = now

    def post_validation(self, metrics: dict[str, float]) -> None:
        """Rank 0's latest validation metrics (``pipeline.validation.validate``)."""
        self.state.validation = dict(metrics)
        self.state.updated_s = time.time()

    def post_collapse(self, rank: int, message: str) -> None:
        """A rank stopped because training collapsed (``TrainingCollapsedError``'s message).

        The first report is kept: under DDP every rank stops at the same step, for the same
        reason."""
        if self.state.collapse is None:
            self.state.collapse = f"rank {rank}: {message}"
        self.state.updated_s = time.time()

    def snapshot(self) -> BoardState:
        return self.state


def start_board() -> Any:
    """Create the board actor on the current Ray cluster (no CPU reserved)."""
    return ray.remote(num_cpus=0)(ProgressBoard).remote()


def format_duration(seconds: float) -> str:
    seconds = max(0, round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


def progress_line(state: BoardState, batch_size: int) -> str:
    """``step S/T  loss L  R samples/s  ETA D`` from a board snapshot (rank 0's view)."""
    if not state.ranks:
        return "waiting for workers to start"
    step = state.ranks.get(0, next(iter(state.ranks.values()))).step
    parts = [f"step {step}/{state.total_steps}"]
    if state.loss is not None:
        parts.append(f"loss {state.loss:.4f}")
    if state.samples_per_s:
        parts.append(f"{state.samples_per_s:.1f} samples/s")
        # The wall rate once there is one: validations, checkpoints and logging take time
        # that the steps' own rate does not count.
        s_per_step = state.wall_s_per_step or batch_size / state.samples_per_s
        parts.append(f"ETA {format_duration((state.total_steps - step) * s_per_step)}")
    parts += validation_summary(state.validation)
    if state.attempts > 1:
        parts.append(f"(restart {state.attempts - 1})")
    return "  ".join(parts)


def validation_summary(metrics: dict[str, float]) -> list[str]:
    """The progress line's part for the latest validation (empty before the first)."""
    parts = [f"val loss {metrics['val_loss']:.4f}"] if "val_loss" in metrics else []
    if VS_STRAIGHT in metrics:
        ratio = metrics[VS_STRAIGHT]
        worse = ": WORSE than a constant step" if ratio > 1.0 else ""
        parts.append(f"ATE5 {ratio:.2f}x straight-ahead{worse}")
    if metrics.get(DEPTH_VARIATION, FLAT_DEPTH_CV) < FLAT_DEPTH_CV:
        parts.append(f"depth FLAT (variation {metrics[DEPTH_VARIATION]:.2f})")
    for network, key in LIVE_CHANNELS.items():
        if metrics.get(key, DEAD_LAYER_SHARE) < DEAD_LAYER_SHARE:
            parts.append(f"{network} layer DEAD ({metrics[key]:.0%} of its channels fire)")
    if metrics.get(STATIC_T_SHARE, 0.0) > IMAGE_READER_SHARE:
        parts.append(f"pose from single images (static share {metrics[STATIC_T_SHARE]:.2f})")
    return parts


class ProgressPrinter:
    """A daemon thread printing the board's progress line until :meth:`stop`."""

    def __init__(
        self,
        board: Any,
        batch_size: int,
        stream: TextIO = sys.stderr,
        interval_s: float = POLL_INTERVAL_S,
    ) -> None:
        self.board, self.batch_size, self.stream = board, batch_size, stream
        self.interval_s = interval_s
        self.last: BoardState | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="progress", daemon=True)
        self._tty = stream.isatty()
        self._last_plain_s = 0.0
        self._last_text = ""

    def start(self) -> ProgressPrinter:
        self._thread.start()
        return self

    def poll(self) -> BoardState | None:
        """Read the board once (None when the actor is unreachable)."""
        try:
            self.last = ray.get(self.board.snapshot.remote(), timeout=10)
        except (ray.exceptions.RayError, TimeoutError):
            return None
        return self.last

    def _emit(self, text: str, final: bool = False) -> None:
        if self._tty:
            self.stream.write(f"\r\x1b[2K{text}" + ("\n" if final else ""))
        elif final or time.monotonic() - self._last_plain_s >= PLAIN_LINE_INTERVAL_S:
            self.stream.write(text + "\n")
            self._last_plain_s = time.monotonic()
        self.stream.flush()

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            state = self.poll()
            if state is None:
                continue
            text = progress_line(state, self.batch_size)
            if text != self._last_text:
                self._emit(text)
                self._last_text = text

    def stop(self) -> BoardState | None:
        """Stop the thread, print the final line and return the last snapshot."""
        self._stop.set()
        self._thread.join()
        state = self.poll() or self.last
        if state is not None:
            self._emit(progress_line(state, self.batch_size), final=True)
        return state
