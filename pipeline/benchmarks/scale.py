"""Ingest at scale: 100k+ frames through ``jobs/ingest.py``, frames/s and memory over time.

    python jobs/benchmark.py scale [--frames 100000] [--quick]

The input is a fleet-like ``sessions`` root of small synthetic frames (64x48, 10 Hz,
stop-and-go): a pool of rendered sessions, each hard-linked into several session folders
under new names (rendering 100k frames would take longer than ingesting them; the ingest reads
every file either way). The real job runs as a user runs it (``python jobs/ingest.py``,
embedded local Ray, 2 workers, default dedup and chunking), twice: at a quarter of the frames
and at all of them. While it runs, the resident memory of the driver and of every Ray worker
is sampled; streaming means the peaks do not grow with the input (a task holds one chunk, the
driver merges one unit record at a time). The manifest must have exactly one row per input
frame.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil
import pyarrow.parquet as pq

from ingest.synthetic import SynthConfig, write_dataset

REPO = Path(__file__).resolve().parents[2]
SIZE = (64, 48)
POOL_SESSIONS = 8
SAMPLE_EVERY_S = 0.25


def make_input(root: Path, frames: int, frames_per_session: int) -> int:
    """A sessions root of ``frames`` frames (rounded up to whole sessions); returns the count."""
    pool = root / "pool"
    if not pool.exists():
        config = SynthConfig(
            num_sequences=POOL_SESSIONS,
            num_frames=frames_per_session,
            width=SIZE[0],
            height=SIZE[1],
            seed=7,
            path="procedural",
            num_movers=1,
        )
        write_dataset(config, "sessions", pool, workers=2)
    sessions = sorted(p for p in pool.iterdir() if p.is_dir())
    out = root / f"input-{frames}"
    count = copy = 0
    while count < frames:
        source = sessions[copy % len(sessions)]
        target = out / f"drive_{copy:05d}"
        (target / "images").mkdir(parents=True)
        for item in source.iterdir():
            if item.is_file():
                os.link(item, target / item.name)
        for image in (source / "images").iterdir():
            os.link(image, target / "images" / image.name)
            count += 1
        copy += 1
    return count


class MemorySampler:
    """Peak RSS of a process (the driver) and of its Ray worker processes, sampled."""

    def __init__(self, pid: int) -> None:
        self.driver = psutil.Process(pid)
        self.peak_driver = self.peak_worker = self.peak_total = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> MemorySampler:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                driver = self.driver.memory_info().rss
                children = self.driver.children(recursive=True)
            except psutil.NoSuchProcess:
                return
            workers, everything = [], driver  # Ray workers; and with raylet, GCS, agents
            for child in children:
                try:
                    rss = child.memory_info().rss
                    title = child.cmdline()[:1]
                except psutil.NoSuchProcess:
                    continue
                everything += rss
                if title and title[0].startswith("ray::"):  # a task worker's process title
                    workers.append(rss)
            self.peak_driver = max(self.peak_driver, driver)
            self.peak_worker = max(self.peak_worker, max(workers, default=0))
            self.peak_total = max(self.peak_total, everything)
            time.sleep(SAMPLE_EVERY_S)


def run_ingest(source: Path, out: Path) -> tuple[float, MemorySampler]:
    command = [sys.executable, str(REPO / "jobs" / "ingest.py"), "--source", "sessions",
               "--input", str(source), "--out", str(out), "--workers", "2",
               "--no-mlflow"]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    started = time.perf_counter()
    job = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    with MemorySampler(job.pid) as sampler:
        _, stderr = job.communicate()
    seconds = time.perf_counter() - started
    if job.returncode != 0:
        raise RuntimeError(f"ingest failed:\n{stderr.decode()[-3000:]}")
    return seconds, sampler


def benchmark_scale(frames: int, quick: bool) -> str:
    frames = 4_000 if quick else frames
    per_session = 500 if quick else 2_500  # 2.5 chunks of the default 1000 frames
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        root = Path(tmp)
        for size in (frames // 4, frames):
            count = make_input(root, size, per_session)
            out = root / f"out-{size}"
            seconds, memory = run_ingest(root / f"input-{size}", out)
            manifest_rows = pq.read_metadata(out / "manifest.parquet").num_rows
            summary = json.loads((out / "summary.json").read_text())
            rows.append((count, seconds, memory, manifest_rows, summary))
    mib = 1024 * 1024
    lines = [
        f"Input: `sessions` layout, {SIZE[0]}x{SIZE[1]} synthetic frames at 10 Hz, sessions of "
        f"{per_session} frames ({POOL_SESSIONS} rendered sessions hard-linked under new names); "
        "`python jobs/ingest.py --workers 2 --no-mlflow` with the default dedup and chunking, "
        f"embedded local Ray; memory sampled every {SAMPLE_EVERY_S} s.",
        "",
        "| input frames | sessions | units (chunks) | seconds | frames/s | manifest rows | "
        "kept | samples | peak RSS driver (MiB) | peak RSS one worker (MiB) | peak RSS all (MiB) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for count, seconds, memory, manifest_rows, summary in rows:
        units = sum(s["chunks"] for s in summary["sessions"].values())
        lines.append(
            f"| {count:,} | {len(summary['sessions'])} | {units} | {seconds:.0f} | "
            f"{count / seconds:,.0f} | {manifest_rows:,} | {summary['kept']:,} | "
            f"{summary['samples']:,} | {memory.peak_driver / mib:.0f} | "
            f"{memory.peak_worker / mib:.0f} | {memory.peak_total / mib:.0f} |"
        )
    small, large = rows[0], rows[-1]
    accounted = all(r[3] == r[0] for r in rows)
    growth = large[2].peak_total / small[2].peak_total
    lines += [
        "",
        f"- Every input frame is a manifest row: {'yes' if accounted else 'NO'} "
        f"({large[3]:,} rows for {large[0]:,} frames).",
        f"- Memory with {large[0] / small[0]:.0f}x the frames: peak of all processes "
        f"{growth:.2f}x, driver {large[2].peak_driver / small[2].peak_driver:.2f}x, one worker "
        f"{large[2].peak_worker / small[2].peak_worker:.2f}x (flat means ~1x).",
    ]
    return "\n".join(lines)
