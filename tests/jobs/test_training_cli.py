"""The training jobs' command line as a user meets it: fast help with every default, numbers
range-checked, user errors in one line."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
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


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.parametrize("how", ["ctrl-c", "kill"])
def test_ctrl_c_or_kill_stops_a_training_job_cleanly(tmp_path: Path, how: str) -> None:
    """Ctrl-C in a terminal (SIGINT to the whole foreground process group), or ``kill PID``
    (SIGTERM to the job alone, as ``ray job stop`` sends it), while the job trains: it stops
    within seconds with exit 130 and one line saying how to resume, no traceback, its mlflow
    run marked killed and no Ray process left behind."""
    from mlflow.tracking import MlflowClient

    from ingest.run import ingest_sequential
    from ingest.session import IngestOptions
    from ingest.synthetic import SynthConfig, write_dataset

    write_dataset(SynthConfig(num_sequences=3, num_frames=12, width=64, height=64, seed=1),
                  "sessions", tmp_path / "src")  # fmt: skip
    ingest_sequential("sessions", tmp_path / "src", str(tmp_path / "shards"),
                      IngestOptions(val_sessions=("session_0002",)))  # fmt: skip
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    command = [sys.executable, "jobs/pretrain.py", "--shards", str(tmp_path / "shards"),
               "--mlflow-uri", uri, "--storage", str(tmp_path / "runs"), "--set",
               "optim.epochs=400", "--set", "data.height=64", "--set", "data.width=64"]  # fmt: skip
    job = subprocess.Popen(
        command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True,  # its own group, as a terminal's foreground job
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(job.stderr), daemon=True)
    reader.start()
    deadline = time.monotonic() + 240
    while not any(line.startswith("step ") for line in lines) and time.monotonic() < deadline:
        assert job.poll() is None, "".join(lines)
        time.sleep(0.5)
    assert any(line.startswith("step ") for line in lines), "training never started"
    if how == "ctrl-c":
        os.killpg(job.pid, signal.SIGINT)
    else:
        os.kill(job.pid, signal.SIGTERM)
    started = time.monotonic()
    try:
        code = job.wait(timeout=60)
    finally:
        if job.poll() is None:
            os.killpg(job.pid, signal.SIGKILL)
    reader.join(timeout=10)
    err = "".join(lines)
    assert code == 130, err[-3000:]
    assert time.monotonic() - started < 30
    assert "pretrain: interrupted; stopping the workers. The same command resumes" in err
    assert "Traceback" not in err and "***" not in err
    (run,) = MlflowClient(tracking_uri=uri).search_runs(
        [e.experiment_id for e in MlflowClient(tracking_uri=uri).search_experiments()]
    )
    assert run.info.status == "KILLED"
    time.sleep(3)
    assert subprocess.run(["pgrep", "-g", str(job.pid)], capture_output=True).stdout == b""
