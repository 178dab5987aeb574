"""Generate a whole synthetic dataset in one layout, one sequence per worker process.

Sequences are independent (their own seeds, their own folders), so the output does not
depend on the number of workers or the order in which sequences finish.
"""

from __future__ import annotations

import multiprocessing
import queue
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2

from ingest.synthetic.layouts import PREPARERS, WRITERS, check_layout
from ingest.synthetic.sequence import SynthConfig, make_path, make_sequence, render_sequence

POLL_S = 0.2  # how often the parent collects progress ticks from the workers

# Progress callback: (frames done, frames total).
Progress = Callable[[int, int], None]

_worker_ticks: multiprocessing.Queue | None = None


@dataclass(frozen=True, slots=True)
class SequenceInfo:
    """What was written for one sequence: index, path origin, frame count and folder."""

    index: int
    source: str
    num_frames: int
    folder: Path


def write_sequence(
    layout: str, config: SynthConfig, index: int, out: Path, tick: Callable[[], None] | None = None
) -> SequenceInfo:
    """Build, render and write sequence ``index`` (in this process)."""
    sequence = make_sequence(config, index)
    folder = WRITERS[layout](
        sequence, render_sequence(sequence), out, tick if tick is not None else _no_tick
    )
    return SequenceInfo(
        index=index, source=sequence.path.source, num_frames=sequence.num_frames, folder=folder
    )


def _no_tick() -> None:
    """A progress tick that reports nowhere."""


def _init_worker(ticks: multiprocessing.Queue) -> None:
    """Worker start-up: one OpenCV thread per process (one process per core), tick queue."""
    global _worker_ticks
    cv2.setNumThreads(1)
    _worker_ticks = ticks


def _worker_tick() -> None:
    if _worker_ticks is not None:
        _worker_ticks.put(1)


def _write_in_worker(layout: str, config: SynthConfig, index: int, out: Path) -> SequenceInfo:
    return write_sequence(layout, config, index, out, _worker_tick)


def write_dataset(
    config: SynthConfig,
    layout: str,
    out: Path | str,
    *,
    workers: int = 1,
    progress: Progress | None = None,
) -> list[SequenceInfo]:
    """Write ``config.num_sequences`` sequences in ``layout`` under ``out``.

    Args:
        config: what to generate.
        layout: one of ``layouts.LAYOUTS``.
        out: dataset root (created if missing; existing files of the same names are replaced).
        workers: processes; 1 renders in this process.
        progress: called with (frames done, frames total) after every frame.

    Returns:
        One ``SequenceInfo`` per sequence, in index order.
    """
    check_layout(layout)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    for index in range(config.num_sequences):
        make_path(config, index)  # fail fast on a bad KITTI range, before any work starts
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if layout in PREPARERS:
        PREPARERS[layout](out, config)
    total = config.num_sequences * config.num_frames
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    indices = range(config.num_sequences)
    if workers == 1 or config.num_sequences == 1:
        return [write_sequence(layout, config, i, out, tick) for i in indices]
    context = multiprocessing.get_context("spawn")  # no fork of a threaded parent
    ticks = context.Queue()
    with ProcessPoolExecutor(
        max_workers=min(workers, config.num_sequences),
        mp_context=context,
        initializer=_init_worker,
        initargs=(ticks,),
    ) as pool:
        futures = [pool.submit(_write_in_worker, layout, config, i, out) for i in indices]
        _drain_until_done(futures, ticks, tick)
        failed = [f for f in futures if f.done() and f.exception() is not None]
        if failed:
            pool.shutdown(wait=True, cancel_futures=True)
            raise failed[0].exception()
        return [f.result() for f in futures]


def _drain_until_done(
    futures: list[Future], ticks: multiprocessing.Queue, tick: Callable[[], None]
) -> None:
    """Forward worker ticks until every future is done (stops early on a failure)."""
    while True:
        try:
            ticks.get(timeout=POLL_S)
            tick()
        except queue.Empty:
            if all(f.done() for f in futures):
                break
            if any(f.done() and f.exception() is not None for f in futures):
                break
    while True:
        try:
            ticks.get_nowait()
            tick()
        except queue.Empty:
            break
