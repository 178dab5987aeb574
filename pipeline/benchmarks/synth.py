"""Throughput of the synthetic world: frames per second on one core (one process, one thread).

``benchmark_synth`` returns a Markdown section for BENCHMARKS.md (``jobs/benchmark.py synth``).
"""

from __future__ import annotations

import platform
import sys
import tempfile
import time

import cv2

from ingest.synthetic import (
    SynthConfig,
    make_sequence,
    render_sequence,
    write_dataset,
)

SIZES = ((320, 320), (1242, 375))
TARGET_FPS_320 = 10.0  # target: at least 10 frames/s per core at 320x320


def _render_fps(config: SynthConfig) -> tuple[float, float]:
    """Seconds and frames/s of rendering one sequence whose world is already built."""
    sequence = make_sequence(config, 0)
    next(render_sequence(sequence, range(1)))  # warm-up: first-call allocations
    start = time.perf_counter()
    for _ in render_sequence(sequence):
        pass
    seconds = time.perf_counter() - start
    return seconds, config.num_frames / seconds


def _dataset_fps(config: SynthConfig) -> tuple[float, float]:
    """Seconds and frames/s of writing a KITTI-layout dataset, world building included."""
    with tempfile.TemporaryDirectory(prefix="bench_synth_") as folder:
        start = time.perf_counter()
        write_dataset(config, "kitti", folder, workers=1)
        seconds = time.perf_counter() - start
    frames = config.num_sequences * config.num_frames
    return seconds, frames / seconds


def benchmark_synth(quick: bool) -> str:
    """Measure single-core frames/s at 320x320 and 1242x375; return a Markdown body.

    Args:
        quick: fewer frames (a smoke run); the full run renders 50 frames per size.
    """
    num_frames = 10 if quick else 50
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one core: OpenCV's remap would otherwise use every core
    rows = []
    try:
        for width, height in SIZES:
            config = SynthConfig(
                num_sequences=1, num_frames=num_frames, width=width, height=height, seed=0
            )
            seconds, fps = _render_fps(config)
            rows.append(
                f"| {width}x{height} | render (world prebuilt) | {num_frames} | "
                f"{seconds:.2f} | {fps:.1f} |"
            )
            seconds, fps = _dataset_fps(config)
            rows.append(
                f"| {width}x{height} | kitti layout: world built, RGB + depth PNGs written | "
                f"{num_frames} | {seconds:.2f} | {fps:.1f} |"
            )
    finally:
        cv2.setNumThreads(threads)
    header = [
        f"One process, one OpenCV thread (= one core); procedural path with stops, 3 moving "
        f"cars, 1x colour sampling with prefiltered textures. Target: >= {TARGET_FPS_320:.0f} "
        "frames/s per core at 320x320. "
        f"Python {platform.python_version()}, {platform.machine()}.",
        "",
        "| size | what | frames | seconds | frames/s per core |",
        "|---|---|---|---|---|",
    ]
    return "\n".join([*header, *rows]) + "\n"


if __name__ == "__main__":
    sys.stdout.write(benchmark_synth(quick="--quick" in sys.argv))
