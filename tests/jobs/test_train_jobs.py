"""The training jobs for real: 2 Ray Train workers (gloo DDP) over real, deliberately uneven
shards, logging to a real sqlite mlflow store.

- ``jobs/pretrain.py`` then ``jobs/finetune.py --init-from <run id>`` as a user runs them
  (subprocesses, embedded local Ray): params, metrics, images, checkpoints, the logged depth
  and pose models (loaded back by run id and run), lineage tags both ways; then resubmitting
  the pre-train with a larger budget resumes the same Ray run and the same mlflow run, with
  no metric step logged twice.
- A worker process killed with SIGKILL mid-run: training restores from the last checkpoint
  and finishes the same number of steps, every rank the same, no duplicate steps in mlflow.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import mlflow
import mlflow.pytorch
import numpy as np
import pytest
import ray
import torch
from mlflow.tracking import MlflowClient

from ingest.run import ingest_sequential
from ingest.session import IngestOptions
from ingest.synthetic import SynthConfig, write_dataset
from pipeline import tracking
from pipeline.benchmarks.learning_runs import Arm, train_arm
from pipeline.checkpoint import load_checkpoint
from pipeline.config import load_config
from pipeline.job_output import job_result
from pipeline.metric_names import logged_name
from pipeline.progress import start_board
from pipeline.train_loop import JobSpec, TrainingCollapsedError, fit
from pipeline.training_job import JobError, check_cluster

pytestmark = [pytest.mark.ray, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
HEIGHT, WIDTH = 48, 64
TINY_TOML = f"""
[data]
height = {HEIGHT}
width = {WIDTH}
[depth_net]
width_mult = 0.25
[pose_net]
width_mult = 0.25
[schedule]
log_every = 2
image_every = 4
checkpoint_every = 4
val_max_samples = 16
"""


def _ingest(root: Path, layout: str, source: str, val: str, sequences: int) -> Path:
    write_dataset(
        SynthConfig(
            num_sequences=sequences,
            num_frames=14,
            width=WIDTH,
            height=HEIGHT,
            seed=3,
            path="procedural",
            stop_every_s=0.0,
            num_movers=0,
        ),
        layout,
        root / "src",
    )
    # 12 samples per session in shards of 5, 5 and 2: uneven on purpose (docs/ecosystem.md #11).
    options = IngestOptions(max_samples_per_shard=5, val_fraction=0.0, val_sessions=(val,))
    ingest_sequential(source, root / "src", str(root / "shards"), options)
    return root / "shards"


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("train_jobs")
    config = root / "tiny.toml"
    config.write_text(TINY_TOML)
    return {
        "fleet": _ingest(root / "fleet", "sessions", "sessions", "session_0003", 4),
        "kitti": _ingest(root / "kitti", "kitti", "kitti-odometry", "02", 3),
        "config": config,
    }


def _run_job(script: str, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "MLFLOW_TRACKING_URI")}
    env["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    result = subprocess.run(
        [sys.executable, str(REPO / "jobs" / script), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=400,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    return result


def _only_run(client: MlflowClient, experiment: str):
    found = client.get_experiment_by_name(experiment)
    assert found is not None, f"no experiment {experiment}"
    runs = client.search_runs([found.experiment_id])
    assert len(runs) == 1
    return runs[0]


def _steps(client: MlflowClient, run_id: str, key: str) -> list[int]:
    """The steps at which training metric ``key`` was logged (under its grouped name)."""
    return [m.step for m in client.get_metric_history(run_id, logged_name(key))]


def _artifact_paths(client: MlflowClient, run_id: str, path: str | None = None) -> set[str]:
    paths = set()
    for entry in client.list_artifacts(run_id, path):
        paths.add(entry.path)
        if entry.is_dir:
            paths |= _artifact_paths(client, run_id, entry.path)
    return paths


def test_pretrain_finetune_and_resubmission(data: dict[str, Path], tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    common = ["--workers", "2", "--config", str(data["config"]), "--mlflow-uri", uri]
    common += ["--storage", str(tmp_path / "runs")]
    fleet = ["--shards", str(data["fleet"])]
    out = _run_job("pretrain.py", *fleet, "--max-steps", "8", *common)
    assert "step 8/8" in out.stderr and "dashboard: " in out.stderr
    # The final progress line carries the last validation, pose against straight-ahead.
    final_line = out.stderr.split("step 8/8")[-1].splitlines()[0]
    assert "val loss " in final_line and "x straight-ahead" in final_line

    client = MlflowClient(tracking_uri=uri)
    run = _only_run(client, "pretrain-d1m")
    run_id = run.info.run_id
    assert run.info.status == "FINISHED"
    assert run.data.params["optim.lr_depth"] == "0.002"  # the cpu preset (auto on a CPU)
    assert run.data.params["job.workers"] == "2"
    assert run.data.params["data.height"] == str(HEIGHT)
    assert run.data.tags["stage"] == "pretrain"
    summary = json.loads((data["fleet"] / "summary.json").read_text())
    assert run.data.tags["dataset_digest"] == summary["digest"]
    assert run.inputs.dataset_inputs[0].dataset.digest == summary["digest"][:36]
    assert _steps(client, run_id, "loss") == [2, 4, 6, 8]
    for key in ("train/photometric", "train/smoothness", "lr/depth_net", "lr/pose_net",
                "perf/samples_per_s", "grad/norm", "grad/pose_net_rgb_input"):  # fmt: skip
        assert key in run.data.metrics, key
    assert not [key for key in run.data.metrics if "/" not in key], "every metric is grouped"
    # Validation on the held-out session at every checkpoint, with the pose net's ATE.
    assert _steps(client, run_id, "val_loss") == [4, 8]
    assert np.isfinite(run.data.metrics["val/ate5_mean"])
    # The job names the kept checkpoint of lowest validation loss.
    val_loss = {m.step: m.value for m in client.get_metric_history(run_id, "val/loss")}
    printed = job_result(out.stdout)
    assert printed["run_id"] == run_id
    best_step = load_checkpoint(printed["best_checkpoint"])["state"]["step"]
    assert best_step == min(val_loss, key=val_loss.get)
    artifacts = _artifact_paths(client, run_id)
    assert {"checkpoint/last/checkpoint.pt", "config.json"} <= artifacts
    assert any(p.startswith("images/samples+step+4") for p in artifacts)

    # The final models load back by run id and predict at the training size.
    mlflow.set_tracking_uri(uri)
    images = torch.rand(3, 3, HEIGHT, WIDTH)
    pose = mlflow.pytorch.load_model(f"runs:/{run_id}/pose")
    assert pose(images, images.flip(0)).shape == (3, 4, 4)
    depth = mlflow.pytorch.load_model(f"runs:/{run_id}/depth")
    assert depth(images).shape == (3, 1, HEIGHT, WIDTH)

    # Fine-tune on the KITTI-layout shards from the pre-train's mlflow run id, and register
    # its models.
    tuned = _run_job(
        "finetune.py",
        "--shards",
        str(data["kitti"]),
        "--init-from",
        run_id,
        "--max-steps",
        "4",
        "--register-model",
        "vo",
        *common,
    )
    finetune = _only_run(client, "finetune-kitti")
    (line,) = [ln for ln in tuned.stdout.splitlines() if ln.startswith("mlflow: run ")]
    assert "; models: depth models:/" in line and "(registered as vo-depth v1)" in line
    assert ", pose models:/" in line and "(registered as vo-pose v1)" in line
    for kind in ("depth", "pose"):
        version = client.get_model_version(f"vo-{kind}", "1")
        assert version.tags["run_id"] == finetune.info.run_id
        assert version.tags["init_from_run_id"] == run_id and version.tags["model"] == kind
        assert version.tags["dataset_digest"] == finetune.data.tags["dataset_digest"]
    assert finetune.info.status == "FINISHED"
    assert finetune.data.tags["init_from_run_id"] == run_id
    assert finetune.data.tags["init_from_experiment"] == "pretrain-d1m"
    assert run_id in finetune.data.tags["mlflow.note.content"]
    assert client.get_run(run_id).data.tags["finetuned_by"] == finetune.info.run_id
    assert _steps(client, finetune.info.run_id, "loss") == [2, 4]

    # Resubmitting the pre-train with a larger budget resumes: same Ray run, same mlflow run.
    out = _run_job("pretrain.py", *fleet, "--max-steps", "12", *common)
    assert f"resumed run {run_id}" in out.stderr
    assert _only_run(client, "pretrain-d1m").info.run_id == run_id
    assert _steps(client, run_id, "loss") == [2, 4, 6, 8, 10, 12]
    assert _steps(client, run_id, "val_loss") == [4, 8, 12]
    # 36 train samples / batch 4 = 9 steps per epoch: the epoch's wall time at its end.
    assert _steps(client, run_id, "epoch_time_s") == [9]
    checkpoint = client.download_artifacts(run_id, "checkpoint/last", str(tmp_path / "dl"))
    assert load_checkpoint(checkpoint)["state"]["step"] == 12


def test_a_benchmark_arm_that_collapses_is_kept_at_its_last_checkpoint(
    data: dict[str, Path], tmp_path: Path
) -> None:
    """The learning benchmark trains each arm as a job: one that collapses after a checkpoint
    must come back as a stopped arm, scored at that checkpoint, not end the benchmark."""
    blow_up = ("optim.lr_depth=1e30", "optim.lr_pose=1e30", "optim.warmup_steps=0",
               "optim.collapse_patience=2")  # fmt: skip
    arm = Arm("collapsing", (data["config"],), blow_up)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    # 10 steps: a checkpoint every step (a tenth of the run); the loss is finite at step 1.
    run = train_arm(arm, data["kitti"], 10, tmp_path, uri)
    assert run.stopped.startswith("training collapsed: rank ")
    assert 1 <= run.steps < 10
    assert load_checkpoint(run.checkpoint)["state"]["step"] == run.steps
    status = MlflowClient(tracking_uri=uri).get_run(run.run_id).info.status
    assert status == "FAILED"


def test_a_killed_worker_restarts_from_the_checkpoint_and_finishes(
    data: dict[str, Path], tmp_path: Path, local_ray: None
) -> None:
    total, checkpoint_every, kill_after = 12, 4, 5
    overrides = [f"schedule.checkpoint_every={checkpoint_every}", "schedule.log_every=1"]
    cfg = load_config("cpu", path=data["config"], overrides=overrides)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("kill-test")
    job = JobSpec(
        shards=str(data["fleet"]),
        storage=str(tmp_path / "runs"),
        run_name="kill-test",
        workers=2,
        max_steps=total,
        max_failures=2,
        tracking_uri=uri,
        mlflow_run_id=run_id,
    )
    board = start_board()
    killed: list[int] = []

    # The controller registers a reported checkpoint when it next polls the workers; a kill
    # before that would restart from an older one. Wait until it is in the run's snapshot.
    snapshot = tmp_path / "runs" / "kill-test" / "checkpoint_manager_snapshot.json"

    def kill_rank_1_once() -> None:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not killed:
            state = ray.get(board.snapshot.remote())
            rank1 = state.ranks.get(1)
            registered = snapshot.is_file() and "checkpoint_" in snapshot.read_text()
            if rank1 and rank1.attempt == 1 and rank1.step >= kill_after and registered:
                os.kill(rank1.pid, signal.SIGKILL)
                killed.append(rank1.pid)
            time.sleep(0.05)

    killer = threading.Thread(target=kill_rank_1_once, daemon=True)
    killer.start()
    result = fit(cfg, job, board)
    killer.join(timeout=5)
    tracker.end()

    assert killed, "the worker was never killed"
    state = ray.get(board.snapshot.remote())
    assert state.attempts == 2
    # The new worker group started from a checkpoint, not from scratch.
    starts = {attempt: start for attempt, _, start in state.joins}
    assert starts[1] == 0 and starts[2] > 0 and starts[2] % checkpoint_every == 0
    # Every rank finished, at the same step, on shards of 5, 5 and 2 samples.
    assert {rank: s.step for rank, s in state.ranks.items()} == {0: total, 1: total}
    assert all(s.finished for s in state.ranks.values())
    with result.checkpoint.as_directory() as directory:
        assert load_checkpoint(directory)["state"]["step"] == total
    # Steps 5.. were replayed after the restart but each step is logged once.
    client = MlflowClient(tracking_uri=uri)
    assert _steps(client, run_id, "loss") == list(range(1, total + 1))


def test_a_collapsed_run_stops_at_once_and_is_not_retried(
    data: dict[str, Path], tmp_path: Path, local_ray: None
) -> None:
    # Rates that blow both networks up within a step or two: the loss turns non-finite, or
    # the depth sigmoids saturate and no gradient reaches the depth net's input any more.
    overrides = ["optim.lr_depth=1e30", "optim.lr_pose=1e30", "optim.warmup_steps=0",
                 "optim.collapse_patience=2", "schedule.checkpoint_every=4"]  # fmt: skip
    cfg = load_config("cpu", path=data["config"], overrides=overrides)
    job = JobSpec(
        shards=str(data["fleet"]),
        storage=str(tmp_path / "runs"),
        run_name="collapse-test",
        workers=2,
        max_steps=12,
        max_failures=2,  # for crashed workers; a collapse must not use them
    )
    board = start_board()
    with pytest.raises(TrainingCollapsedError, match=r"rank \d: step \d+: "):
        fit(cfg, job, board)
    state = ray.get(board.snapshot.remote())
    assert state.attempts == 1  # no restart from a checkpoint
    steps = {rank: status.step for rank, status in state.ranks.items()}
    assert set(steps) == {0, 1}
    assert not any(status.finished for status in state.ranks.values())


def test_more_workers_than_the_cluster_can_place_is_refused(local_ray: None) -> None:
    check_cluster(2, 1.0, 0.0)  # exactly the 2 CPUs the local cluster has
    with pytest.raises(JobError, match="3 workers need 3 CPUs, the Ray cluster has 2"):
        check_cluster(3, 1.0, 0.0)
    with pytest.raises(JobError, match="need 1 GPUs, the Ray cluster has 0"):
        check_cluster(1, 1.0, 1.0)
