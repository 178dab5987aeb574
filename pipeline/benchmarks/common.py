"""What the benchmarks share: timing, the BENCHMARKS.md section writer, the benchmark shards
and batches, and the parsing of the learning benchmark's ``--seeds`` / ``--main-run``.

No benchmark imports another; each imports what it shares from here.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import statistics
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import torch

from ingest.run import ingest_sequential
from ingest.session import IngestOptions
from ingest.synthetic import SynthConfig, write_dataset
from pipeline.batch import Batch
from pipeline.checkpoint import code_version
from pipeline.config import TrainConfig

REPO = Path(__file__).resolve().parents[2]
BENCHMARKS_MD = REPO / "BENCHMARKS.md"
HEADER = "# Benchmarks\n\nEvery section is written by `jobs/benchmark.py`; its command is given.\n"
JPEG_QUALITY = 95
# The learning benchmark's learning rate steps every this share of a run (paper: 80 of 200
# epochs); here so that the command line's default and the benchmark's are one number.
LR_STEP_SHARE = 0.4
# A KITTI-like field of view for the benchmark's intrinsics (normalised as in monodepth2).
FX_NORMALISED, FY_NORMALISED = 0.58, 1.92


def median_seconds(fn: Callable[[], object], *, repeats: int, warmup: int) -> float:
    """Median wall time of ``repeats`` calls of ``fn`` after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def machine_line() -> str:
    return (
        f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads), Python {platform.python_version()}"
    )


# Where the code a benchmark measures lives (data, docs and BENCHMARKS.md itself do not count).
CODE_DIRS = ("models", "pipeline", "ingest", "jobs", "infra", "pyproject.toml")


def code_line(repo: Path = REPO) -> str:
    """The commit being measured (``code_version``), marked when tracked code differs from it."""
    commit = code_version(repo)
    if commit == "unknown":
        return "unknown (not a git checkout)"
    try:
        changed = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", *CODE_DIRS],
            capture_output=True,
            text=True,
            cwd=repo,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return f"{commit[:12]} with uncommitted changes" if changed else commit[:12]


def write_section(
    name: str,
    title: str,
    body: str,
    command: str,
    path: Path = BENCHMARKS_MD,
    *,
    code_at_start: str | None = None,
) -> None:
    """Replace (or append) the section ``name`` of BENCHMARKS.md.

    ``code_at_start``: ``code_line()`` when the measurement began; a long benchmark's
    subprocesses import the code as it is when they start, so a change in between is named.
    """
    today = datetime.date.today().isoformat()
    code = code_line()
    if code_at_start is not None and code_at_start != code:
        code = f"{code_at_start}, but the code changed during the run (now {code})"
    section = (
        f"<!-- bench:{name} -->\n## {title}\n\n"
        f"Command: `{command}`  \nMeasured {today} on {machine_line()}; code {code}.\n\n"
        f"{body.strip()}\n<!-- /bench:{name} -->"
    )
    text = path.read_text() if path.exists() else HEADER
    pattern = re.compile(rf"<!-- bench:{name} -->.*?<!-- /bench:{name} -->", re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _: section, text)
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.write_text(text.rstrip("\n") + "\n")


def make_bench_shards(root: Path, sessions: int, frames: int) -> Path:
    """Synthetic fleet sessions at 320x320 ingested into 16-sample train shards."""
    write_dataset(
        SynthConfig(
            num_sequences=sessions,
            num_frames=frames,
            width=320,
            height=320,
            seed=7,
            path="procedural",
            num_movers=1,
        ),
        "sessions",
        root / "src",
        workers=2,
    )
    out = root / "shards"
    options = IngestOptions(jpeg_quality=JPEG_QUALITY, max_samples_per_shard=16, val_fraction=0.0)
    ingest_sequential("sessions", root / "src", str(out), options)
    return out


def samples_per_second(loader, num_batches: int, batch_size: int) -> float:
    """Samples/s of a loader yielding ``num_batches``, after its first batch (worker start-up)."""
    iterator = iter(loader)
    next(iterator)  # workers started, first batch decoded: not part of the rate
    start = time.perf_counter()
    count = sum(1 for _ in iterator)
    assert count == num_batches - 1
    return count * batch_size / (time.perf_counter() - start)


def random_batch(cfg: TrainConfig, device: str | torch.device = "cpu") -> Batch:
    """A batch of random images at ``cfg``'s size and batch with KITTI-like intrinsics."""
    B, H, W = cfg.optim.batch_size, cfg.data.height, cfg.data.width
    N = len(cfg.data.context_offsets)
    K = torch.tensor([[FX_NORMALISED * W, 0, W / 2], [0, FY_NORMALISED * H, H / 2], [0, 0, 1.0]])
    return Batch(
        rgb_tgt=torch.rand(B, 3, H, W, device=device),
        rgb_ctx=torch.rand(B, N, 3, H, W, device=device),
        K=K.expand(B, 3, 3).contiguous().to(device),
    )


def seed_list(text: str) -> tuple[int, ...]:
    """``--seeds 1,2,3`` as a tuple of ints (argparse type)."""
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integer seeds such as 1,2,3, got {text!r}"
        ) from None


def main_run_entry(text: str) -> tuple[int | None, str]:
    """``--main-run RUN_ID`` or ``--main-run SEED=RUN_ID`` as (seed or None, run id)."""
    seed, sep, run_id = text.rpartition("=")
    if not sep:
        return None, text
    try:
        return int(seed), run_id
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected RUN_ID or SEED=RUN_ID with an integer seed, got {text!r}"
        ) from None


def main_run_map(entries: list[tuple[int | None, str]]) -> dict[int | None, str]:
    """The ``--main-run`` entries by seed; a seed given twice is an error."""
    runs: dict[int | None, str] = {}
    for seed, run_id in entries:
        if seed in runs:
            where = "without a seed" if seed is None else f"for seed {seed}"
            raise ValueError(f"two --main-run {where}: {runs[seed]} and {run_id}")
        runs[seed] = run_id
    return runs
