"""Training the learning benchmark's arms with the real job, or reusing a run trained before.

Every arm trains with ``jobs/pretrain.py --workers 2`` (Ray Train, DDP, the ``cpu`` preset)
and its configuration files (``infra/experiments``), logged to mlflow like any job, with a
validation every tenth of the run (the learning curves). A long run can be scored again
without training it again: ``reuse_arm`` takes it from its mlflow run after checking that it
was trained with this invocation's configuration on data of this size.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline import tracking
from pipeline.benchmarks.common import LR_STEP_SHARE
from pipeline.checkpoint import load_checkpoint
from pipeline.config import TrainConfig, load_config, to_flat_dict
from pipeline.dataset import batches_per_epoch
from pipeline.job_output import job_result
from pipeline.metric_names import logged_name

REPO = Path(__file__).resolve().parents[2]
EXPERIMENTS = REPO / "infra" / "experiments"
MAIN_CONFIG = EXPERIMENTS / "learning-main.toml"
EXPERIMENT = "learning-benchmark"
WORKERS = 2  # Ray Train workers of every run
CURVE_POINTS = 10  # validations (checkpoints) per run


@dataclass(frozen=True)
class Arm:
    """A configuration to train: the main arm's files plus the arm's own (``infra/experiments``)."""

    name: str
    configs: tuple[Path, ...]
    overrides: tuple[str, ...] = ()  # --set, after the files (the seed, a command's --set)
    lr_step_share: float = LR_STEP_SHARE  # the learning rate steps every this share of a run


@dataclass(frozen=True)
class ArmRun:
    name: str
    steps: int
    minutes: float
    checkpoint: str  # the last
    best_checkpoint: str  # lowest validation loss (the last when no other was lower)
    run_id: str
    # Why the run ended before its budget (its collapse), "" when it ran it all; ``steps`` is
    # then its last checkpoint's step, which is what is scored.
    stopped: str = ""


def resolved(arm: Arm, extra: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    return load_config("cpu", paths=arm.configs, overrides=[*arm.overrides, *extra])


def epoch_steps(shards: Path, *, workers: int, batch_size: int) -> int:
    """Optimiser steps per epoch of the training split of ``shards`` (global batch size)."""
    summary = json.loads((shards / "summary.json").read_text())
    return batches_per_epoch(
        summary["samples_per_split"]["train"], world_size=workers, batch_size=batch_size // workers
    )


def schedule_overrides(arm: Arm, steps: int, shards: Path) -> list[str]:
    """The checkpoint (validation) interval and the learning-rate steps of a run of ``steps``.

    ``--max-steps`` cuts the preset's epochs short, so the preset's StepLR (every 8 of 20
    epochs) would never act within a budget of a few epochs; the rate steps every
    ``arm.lr_step_share`` of the run instead: at 40 % and 80 % by default, the paper's shape
    (constant with ``optim.lr_gamma = 1``).
    """
    per_epoch = epoch_steps(shards, workers=WORKERS, batch_size=resolved(arm).optim.batch_size)
    return [
        f"schedule.checkpoint_every={max(steps // CURVE_POINTS, 1)}",
        f"optim.lr_step_epochs={arm.lr_step_share * steps / per_epoch!r}",
    ]


def lr_schedule_text(gamma: float, step_share: float = LR_STEP_SHARE) -> str:
    """The learning-rate schedule ``schedule_overrides`` gives a run, in words."""
    shares = [step_share * k for k in range(1, int(1 / step_share) + 1) if step_share * k < 1]
    if gamma == 1 or not shares:
        return "constant"
    steps = " and ".join(f"{share * 100:.0f} %" for share in shares)
    return ("halved" if gamma == 0.5 else f"times {gamma:g}") + f" at {steps} of each run"


def config_mismatches(params: dict[str, str], expected_cfg: TrainConfig) -> list[str]:
    """How an mlflow run's logged config differs from ``expected_cfg``.

    The job's own parameters (``job.*``) are not compared, nor the settings of a section that
    is disabled (``enabled`` False) in both: they act on nothing. A key the run lacks (the
    config has grown a field since it was trained) matches only where the expected config
    leaves it at the schema's default: a field is added with the default that trains as before.
    """
    expected = tracking.flatten_params(to_flat_dict(expected_cfg))
    defaults = tracking.flatten_params(to_flat_dict(TrainConfig()))
    params = {
        **{key: value for key, value in expected.items() if defaults.get(key) == value},
        **params,
    }
    disabled = [
        key.removesuffix("enabled")
        for key, value in expected.items()
        if key.endswith(".enabled") and value == "False" and params.get(key) == "False"
    ]
    expected = {
        key: value
        for key, value in expected.items()
        if key.endswith(".enabled") or not key.startswith(tuple(disabled))
    }
    return [
        f"{key}: run {params.get(key, '(not logged)')}, expected {value}"
        for key, value in sorted(expected.items())
        if params.get(key) != value
    ]


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name.lower()).strip("-")


def train_arm(arm: Arm, shards: Path, steps: int, root: Path, uri: str) -> ArmRun:
    """Run ``jobs/pretrain.py`` for ``arm``; return its final checkpoint and mlflow run."""
    settings = [*arm.overrides, *schedule_overrides(arm, steps, shards)]
    command = [sys.executable, str(REPO / "jobs" / "pretrain.py"), "--workers", str(WORKERS),
               "--shards", str(shards), "--max-steps", str(steps), "--storage",
               str(root / "runs"), "--experiment", EXPERIMENT, "--data", "kitti",
               "--mlflow-uri", uri, "--run-name", f"{slug(arm.name)}-{steps}",
               *[item for path in arm.configs for item in ("--config", str(path))],
               *[item for o in settings for item in ("--set", o)]]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    started = time.monotonic()
    result = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
    minutes = (time.monotonic() - started) / 60
    printed = job_result(result.stdout)
    if result.returncode != 0:
        return stopped_arm(arm, printed, minutes, result.stderr)
    print(f"  {arm.name}: {steps} steps in {minutes:.1f} min", file=sys.stderr, flush=True)
    if "checkpoint" not in printed or "run_id" not in printed:
        raise RuntimeError(
            f"arm {arm.name!r}: no checkpoint or run id in:\n{result.stdout[-2000:]}"
        )
    checkpoint = printed["checkpoint"]
    return ArmRun(arm.name, steps, minutes, checkpoint, printed.get("best_checkpoint", checkpoint),
                  printed["run_id"])  # fmt: skip


def stopped_arm(arm: Arm, printed: dict[str, str], minutes: float, stderr: str) -> ArmRun:
    """A run that collapsed after writing a checkpoint, marked as stopped and scored at that
    checkpoint, so that one arm's collapse does not cost the others' results; any other
    failure raises."""
    checkpoint = printed.get("checkpoint", "none")
    if "stopped" not in printed or checkpoint == "none" or "run_id" not in printed:
        raise RuntimeError(f"arm {arm.name!r} failed:\n{stderr[-3000:]}")
    steps = load_checkpoint(checkpoint)["state"]["step"]
    print(f"  {arm.name}: {printed['stopped']}; scored at its last checkpoint (step {steps}), "
          f"{minutes:.1f} min", file=sys.stderr, flush=True)  # fmt: skip
    return ArmRun(arm.name, steps, minutes, checkpoint, checkpoint, printed["run_id"],
                  stopped=printed["stopped"])  # fmt: skip


def reuse_arm(arm: Arm, run_id: str, shards: Path, root: Path, uri: str) -> ArmRun:
    """An earlier training run of ``arm``, from its mlflow run: checkpoints, steps, time.

    Two checks that it is the run this invocation would train: its logged config must be the
    arm's (with the schedule of the run's length), and its first epoch must end where an
    epoch of these shards ends (the data are regenerated from the same seeds; the ingest
    digest covers the source paths, a new temporary folder each time, so it cannot tell).
    """
    client = tracking.Tracker(uri).client
    run = client.get_run(run_id)
    if run.info.status != "FINISHED":
        raise ValueError(f"mlflow run {run_id} is {run.info.status}, not FINISHED")
    expected = epoch_steps(shards, workers=int(run.data.params["job.workers"]),
                           batch_size=int(run.data.params["optim.batch_size"]))  # fmt: skip
    epochs = client.get_metric_history(run_id, logged_name("epoch"))
    first_epoch = min((m.step for m in epochs), default=None)
    steps = max(m.step for m in client.get_metric_history(run_id, logged_name("loss")))
    if first_epoch != expected and not (first_epoch is None and steps < expected):
        raise ValueError(
            f"mlflow run {run_id} finished its first epoch at step {first_epoch} ({steps} "
            f"steps in all); an epoch of this benchmark's data is {expected} steps: other "
            "--train-worlds or --quick?"
        )
    wanted = resolved(arm, schedule_overrides(arm, steps, shards))
    mismatches = config_mismatches(run.data.params, wanted)
    if mismatches:
        raise ValueError(
            f"mlflow run {run_id} was not trained as arm {arm.name!r} of this invocation: "
            + "; ".join(mismatches)
        )
    folder = root / "reused" / run_id
    last = tracking.download_run_artifacts(uri, run_id, "checkpoint/last", folder)
    best = last
    if client.list_artifacts(run_id, "checkpoint/best"):
        best = tracking.download_run_artifacts(uri, run_id, "checkpoint/best", folder)
    minutes = (run.info.end_time - run.info.start_time) / 60_000
    print(f"  {arm.name}: reusing mlflow run {run_id} ({steps} steps, {minutes:.1f} min)",
          file=sys.stderr, flush=True)  # fmt: skip
    return ArmRun(arm.name, steps, minutes, str(last), str(best), run_id)
