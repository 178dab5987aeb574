"""The training jobs' command line as a user meets it: fast help with every default, numbers
range-checked, user errors in one line."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def job(*args: str) -> tuple[subprocess.CompletedProcess, float]:
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=120, check=False
    )
    return done, time.monotonic() - started


@pytest.mark.parametrize("script", ["jobs/pretrain.py", "jobs/finetune.py"])
def test_help_is_fast_and_shows_the_defaults(script: str) -> None:
    done, seconds = job(script, "--help")
    assert done.returncode == 0
    assert seconds < 3.0, f"--help took {seconds:.1f} s: something heavy loads before parsing"
    text = " ".join(done.stdout.split())
    assert "--workers WORKERS Ray Train workers (DDP ranks) (default: 1)" in text
    assert f"(default: {REPO / 'data' / 'runs'})" in text  # where --storage points
    assert "CPUs Ray reserves per worker (default: 1.0)" in text
    assert "(default: None)" not in text and "(default: False)" not in text


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--max-steps", "-3", "argument --max-steps: must be at least 0, got -3"),
        ("--workers", "0", "argument --workers: must be at least 1, got 0"),
        ("--loader-workers", "-1", "argument --loader-workers: must be at least 0, got -1"),
        ("--cpus-per-worker", "0", "argument --cpus-per-worker: must be above 0, got 0.0"),
        ("--gpus-per-worker", "-1", "argument --gpus-per-worker: must be at least 0, got -1.0"),
        ("--workers", "two", "argument --workers: 'two' is not an integer"),
    ],
)
def test_numbers_are_range_checked(flag: str, value: str, message: str) -> None:
    done, seconds = job("jobs/pretrain.py", flag, value)
    assert done.returncode == 2 and seconds < 3.0
    assert done.stderr.strip().splitlines()[-1] == f"pretrain: error: {message}"


def test_missing_shards_are_one_line(tmp_path: Path) -> None:
    done, _ = job("jobs/pretrain.py", "--shards", str(tmp_path / "none"), "--no-mlflow")
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"pretrain: error: {tmp_path / 'none'}")
