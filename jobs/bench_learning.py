"""Does it learn? The two-stream model against honest baselines, and the paper's ablation.

    python jobs/benchmark.py learning [--quick] [--steps N] [--arm-steps N] [--sweep-steps N]
                                      [--train-worlds N] [--seeds 1,2,3] [--set KEY=VALUE ...]
                                      [--main-run ID ...] [--reuse ARM=ID ...]

Data (generated, nothing downloaded): KITTI-layout synthetic sequences, each its own world,
whose camera paths follow real KITTI trajectories: training worlds on 120-frame pieces of the
paths of KITTI 00/02/05/08, held-out test worlds on the first 1200 frames of 09 and of 10 (all of
10, three quarters of 09; the paper tests on 09 and 10 whole: long sequences make the 100-800 m
drift segments exist and hold the turns as well as the straights). Every run
trains with ``jobs/pretrain.py --workers 2`` (Ray Train, DDP, the ``cpu`` preset unless
overridden), logged to mlflow like any job (validation on a held-out training world at every
tenth of the run: the learning curves), and is scored by the evaluation code of
``jobs/evaluate.py --run`` on the test sequences and on two training sequences.

Budgets, in steps (the wall time is printed with them): the main run (the paper's model)
``--steps``, once per seed of ``--seeds`` (one run per seed, a mean row, and for each pose
metric the number of seeds that beat the straight-ahead baseline: one seed is an anecdote),
scored at its last checkpoint and at its checkpoint of lowest validation loss (the
job's "best", chosen without labels); the ablation (the paper's Table 4: two-stream and RGB-only
pose nets, each with and without the noise-patch augmentation, train and test side by side)
``--arm-steps`` for every arm alike (0 leaves it out); ``--sweep-steps`` runs the paper's
augmentation sweep (coverage 10-80 %, patch sizes) on that, reduced, budget (0: no sweep).
Every run multiplies its learning rates by ``optim.lr_gamma`` at 40 % and 80 % of its budget
(``schedule_overrides``): halved at the `cpu` preset's 0.5, the shape of the paper's schedule,
which the preset's epoch-wise steps would not reach; constant with ``--set optim.lr_gamma=1``.

Baselines, scored by the same code: zero motion; a constant straight-ahead step (strong under
the per-snippet scale alignment of snippet ATE); a constant depth (median scaled). Beside the
errors, the per-frame yaw and step-length correlations with the ground truth tell odometry
from a constant motion (a pose net with dead towers scored 0.89x straight-ahead that way), and
the static share (``pipeline.metrics.static_pair_shares``: the step length the net predicts for
a frame paired with itself, over the one it predicts for the true pair) tells a net that
measures the motion (near 0) from one that reads it off the first image (near 1), and so does
the stride-2 ratio (``pipeline.metrics.stride2_step_ratios``: the step it predicts for frames
two apart over the one for consecutive frames; about 2, the truth, against 1), on pairs like
those it trained on.

The tables and a learning-curve figure are logged to a ``summary`` run of the experiment
``learning-benchmark`` (tracking store: ``$MLFLOW_TRACKING_URI``, else the project's default),
beside the training runs, and the figure is written to ``docs/learning_curves.png``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mlflow.tracking import MlflowClient

from ingest.run import ingest_sequential
from ingest.session import IngestOptions
from ingest.sources import read_session
from ingest.synthetic import SynthConfig, write_dataset
from pipeline import tracking
from pipeline.checkpoint import AVERAGE_KEY, load_checkpoint
from pipeline.config import TrainConfig, load_config, to_flat_dict
from pipeline.dataset import batches_per_epoch
from pipeline.evaluation import evaluate_sequence, mean_depth_metrics, score_trajectory
from pipeline.inference import load_model
from pipeline.job_output import job_result
from pipeline.metric_names import logged_name
from pipeline.metrics import STRAIGHT_AHEAD_STEP, depth_errors, format_metric
from pipeline.model_evaluation import JPEG_QUALITY, eval_frame, sequence_refs
from pipeline.validation import DEPTH_VARIATION, FLAT_DEPTH_CV, STRIDE2_RATIO

REPO = Path(__file__).resolve().parents[1]
CURVES_PNG = REPO / "docs" / "learning_curves.png"
EXPERIMENT = "learning-benchmark"
CURVE_POINTS = 10  # validations (checkpoints) per run
TRAIN_PATHS, TEST_PATHS = ("00", "02", "05", "08"), ("09", "10")
TEST_FRAMES = 1200  # KITTI 10 has 1201 frames, 09 has 1591
TRAIN_WORLDS = 12
SIZE = 128  # rendered and trained at SIZE x SIZE, the `cpu` preset's network input
WORKERS = 2  # Ray Train workers of every run
# Steps of the main run and of each ablation arm. Longer overfits the pose net: at seed 2 the
# main arm scored 0.72x straight-ahead on test ATE5 after 1000 steps, 0.88x after 6000
# (BENCHMARKS.md "learning", tenth session), while its depth kept improving.
MAIN_STEPS = 1000
LR_STEP_SHARE = 0.4  # the learning rate halves every 40 % of a run (paper: 80 of 200 epochs)
ARMS = {
    "two-stream + patches (paper)": [],
    "two-stream, no patches": ["augment.noise_patches.enabled=false"],
    "RGB-only + patches": ["pose_net.two_stream=false"],
    "RGB-only, no patches": ["pose_net.two_stream=false", "augment.noise_patches.enabled=false"],
}
SWEEP = {
    "patches 10-20 %": ["augment.noise_patches.coverage=[0.1, 0.2]"],
    "patches 40-60 %": ["augment.noise_patches.coverage=[0.4, 0.6]"],
    "patches 60-80 %": ["augment.noise_patches.coverage=[0.6, 0.8]"],
    "patches 40-60 px sides": ["augment.noise_patches.side_px=[40, 60]"],
    "patches 120-140 px sides": ["augment.noise_patches.side_px=[120, 140]"],
}


@dataclass(frozen=True)
class DataSize:
    train_frames: int  # per training world
    train_worlds: int
    test_frames: int  # per test world


def data_size(quick: bool, train_worlds: int = TRAIN_WORLDS) -> DataSize:
    return DataSize(60, 4, 100) if quick else DataSize(120, train_worlds, TEST_FRAMES)


def make_data(root: Path, size: DataSize) -> dict[str, Path]:
    train_src, test_src = root / "train_src", root / "test_src"
    for out, paths, count, seed, length in (
        (train_src, TRAIN_PATHS, size.train_worlds, 11, size.train_frames),
        (test_src, TEST_PATHS, len(TEST_PATHS), 12, size.test_frames),
    ):
        write_dataset(
            SynthConfig(
                num_sequences=count,
                num_frames=length,
                width=SIZE,
                height=SIZE,
                seed=seed,
                path="kitti",
                kitti_sequences=paths,
            ),
            "kitti",
            out,
            workers=2,
        )
    last_train = f"{size.train_worlds - 1:02d}"
    options = IngestOptions(max_samples_per_shard=32, val_fraction=0.0, val_sessions=(last_train,))
    ingest_sequential("kitti-odometry", train_src, str(root / "shards"), options)
    return {"train": train_src, "test": test_src, "shards": root / "shards"}


@dataclass(frozen=True)
class ArmRun:
    name: str
    steps: int
    minutes: float
    checkpoint: str  # the last
    best_checkpoint: str  # lowest validation loss (the last when no other was lower)
    run_id: str


def schedule_overrides(steps: int, shards: Path, overrides: list[str]) -> list[str]:
    """The learning-rate steps of a run of ``steps`` at the paper's share of the run.

    ``--max-steps`` cuts the preset's epochs short, so its StepLR (halve every 8 of 20
    epochs, the paper's 80 of 200) would never act within a budget of a few epochs; here it
    halves at 40 % and 80 % of every run instead, as the paper's schedule does over its 200
    epochs. (Without the decay the last checkpoint is wherever the full rates left it.)
    """
    batch_size = load_config("cpu", overrides=overrides).optim.batch_size
    per_epoch = epoch_steps(shards, workers=WORKERS, batch_size=batch_size)
    return [f"optim.lr_step_epochs={LR_STEP_SHARE * steps / per_epoch!r}"]


def lr_schedule_text(gamma: float) -> str:
    """The learning-rate schedule ``schedule_overrides`` gives a run, in words."""
    if gamma == 1:  # `--set optim.lr_gamma=1`: the steps change nothing
        return "constant"
    steps = " and ".join(f"{share * 100:.0f} %" for share in (LR_STEP_SHARE, 2 * LR_STEP_SHARE))
    return ("halved" if gamma == 0.5 else f"times {gamma:g}") + f" at {steps} of each run"


def epoch_steps(shards: Path, *, workers: int, batch_size: int) -> int:
    """Optimiser steps per epoch of the training split of ``shards`` (global batch size)."""
    summary = json.loads((shards / "summary.json").read_text())
    return batches_per_epoch(
        summary["samples_per_split"]["train"], world_size=workers, batch_size=batch_size // workers
    )


def run_overrides(steps: int, shards: Path, overrides: list[str]) -> list[str]:
    """Every ``--set`` of a benchmark run of ``steps`` with the arm's ``overrides``: its
    checkpoint (validation) interval and learning-rate schedule, then the overrides."""
    checkpoints = f"schedule.checkpoint_every={max(steps // CURVE_POINTS, 1)}"
    return [checkpoints, *schedule_overrides(steps, shards, overrides), *overrides]


def config_mismatches(params: dict[str, str], overrides: list[str]) -> list[str]:
    """How an mlflow run's logged config differs from the ``cpu`` preset with ``overrides``.

    The job's own parameters (``job.*``: shard path, workers) are not compared, nor the
    settings of a section that is disabled (``enabled`` False) in both: they act on nothing.
    A key the run lacks (the config has grown a field since it was trained) matches only
    where this invocation leaves it at the schema's default (``TrainConfig()``): a field is
    added with the default that trains as before it existed (``augment.reversal_probability``
    0 draws nothing); set to anything else, the run was not trained that way.
    """
    expected = tracking.flatten_params(to_flat_dict(load_config("cpu", overrides=overrides)))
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


def train_arm(name: str, overrides: list[str], data: dict[str, Path], steps: int,
              root: Path, uri: str) -> ArmRun:  # fmt: skip
    """Run ``jobs/pretrain.py`` for one arm (``overrides``: its every ``--set``, as
    ``run_overrides`` makes them); return its final checkpoint and mlflow run."""
    command = [sys.executable, str(REPO / "jobs" / "pretrain.py"), "--workers", str(WORKERS),
               "--shards", str(data["shards"]), "--max-steps", str(steps), "--storage",
               str(root / "runs"), "--experiment", EXPERIMENT, "--data", "kitti",
               "--mlflow-uri", uri, "--run-name", f"{_slug(name)}-{steps}",
               *[item for o in overrides for item in ("--set", o)]]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    started = time.monotonic()
    result = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"arm {name!r} failed:\n{result.stderr[-3000:]}")
    minutes = (time.monotonic() - started) / 60
    print(f"  {name}: {steps} steps in {minutes:.1f} min", file=sys.stderr, flush=True)
    printed = job_result(result.stdout)
    if "checkpoint" not in printed or "run_id" not in printed:
        raise RuntimeError(f"arm {name!r}: no checkpoint or run id in:\n{result.stdout[-2000:]}")
    checkpoint = printed["checkpoint"]
    best = printed.get("best_checkpoint", checkpoint)
    return ArmRun(name, steps, minutes, checkpoint, best, printed["run_id"])


def reuse_arm(name: str, run_id: str, overrides: list[str], data: dict[str, Path], root: Path,
              uri: str) -> ArmRun:  # fmt: skip
    """An earlier training run of arm ``name``, from its mlflow run: checkpoints, steps, time.

    For scoring a finished run again without training it again (its checkpoints are
    artifacts). Two checks that it is the run this invocation would train: its logged config
    must be the arm's (``overrides``, with the schedule of the run's length), and it must have
    trained on this data. The data is regenerated from the same seeds, but the ingest digest
    covers the source paths (a new temporary folder each time), so the data check is the epoch
    length: the step of its first ``epoch`` metric must be the number of steps an epoch of
    these shards takes (which --train-worlds and --quick change).
    """
    client = MlflowClient(uri)
    run = client.get_run(run_id)
    if run.info.status != "FINISHED":
        raise ValueError(f"mlflow run {run_id} is {run.info.status}, not FINISHED")
    expected = epoch_steps(
        data["shards"],
        workers=int(run.data.params["job.workers"]),
        batch_size=int(run.data.params["optim.batch_size"]),
    )
    epochs = client.get_metric_history(run_id, logged_name("epoch"))
    first_epoch = min((m.step for m in epochs), default=None)
    steps = max(m.step for m in client.get_metric_history(run_id, logged_name("loss")))
    # A run shorter than an epoch has no epoch metric; it must then be shorter than this
    # data's epoch, which is all that can be checked.
    if first_epoch != expected and not (first_epoch is None and steps < expected):
        raise ValueError(
            f"mlflow run {run_id} finished its first epoch at step {first_epoch} ({steps} "
            f"steps in all); an epoch of this benchmark's data is {expected} steps: other "
            "--train-worlds or --quick?"
        )
    mismatches = config_mismatches(run.data.params, run_overrides(steps, data["shards"], overrides))
    if mismatches:
        raise ValueError(
            f"mlflow run {run_id} was not trained as arm {name!r} of this invocation: "
            + "; ".join(mismatches)
        )
    folder = root / "reused" / run_id
    last = tracking.download_run_artifacts(uri, run_id, "checkpoint/last", folder)
    best = last
    if client.list_artifacts(run_id, "checkpoint/best"):
        best = tracking.download_run_artifacts(uri, run_id, "checkpoint/best", folder)
    minutes = (run.info.end_time - run.info.start_time) / 60_000
    print(f"  {name}: reusing mlflow run {run_id} ({steps} steps, {minutes:.1f} min)",
          file=sys.stderr, flush=True)  # fmt: skip
    return ArmRun(name, steps, minutes, str(last), str(best), run_id)


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name.lower()).strip("-")


def score_model(
    checkpoint: str,
    root: Path,
    names: list[str] | None = None,
    *,
    mirror_average: bool = False,
    averaged: bool = True,
) -> dict[str, float]:
    """Pooled metrics of a checkpoint on the sequences under ``root`` (``names``: only those).

    ``averaged`` False scores the trained weights of a checkpoint that has a weight average.
    """
    model, cfg = load_model(checkpoint, averaged=averaged)
    results = [
        evaluate_sequence(
            model,
            cfg,
            ref.name,
            map(eval_frame, read_session(ref, jpeg_quality=JPEG_QUALITY)),
            batch_size=16,
            depth_crop="none",
            mirror_average=mirror_average,
            static_pairs=True,
            stride_pairs=True,
        )
        for ref in sequence_refs("kitti-odometry", str(root), names or [])
    ]
    return _pool([r.metrics() for r in results])


def score_baselines(root: Path, names: list[str] | None = None) -> dict[str, dict[str, float]]:
    zero, straight, depth_rows = [], [], []
    for ref in sequence_refs("kitti-odometry", str(root), names or []):
        frames = [eval_frame(record) for record in read_session(ref, jpeg_quality=JPEG_QUALITY)]
        gt = np.stack([f.pose for f in frames])
        for store, step in ((zero, np.eye(4)), (straight, STRAIGHT_AHEAD_STEP)):
            motions = np.repeat(step[None], len(gt) - 1, axis=0)
            store.append(score_trajectory(ref.name, gt, motions).metrics())
        for frame in frames:
            if frame.depth is not None:
                constant = np.ones_like(frame.depth)
                depth_rows.append(depth_errors(frame.depth, constant, garg_crop=False)[0])
    depth = {f"depth_{k}": v for k, v in mean_depth_metrics(depth_rows).items()}
    return {
        "zero motion": _pool(zero),
        "constant straight-ahead": _pool(straight),
        "constant depth": depth,
    }


def _pool(per_sequence: list[dict[str, float]]) -> dict[str, float]:
    """Frame-weighted mean of each metric over sequences (NaN where none has it)."""
    keys = set().union(*per_sequence)
    pooled = {}
    for key in keys:
        pairs = [(m[key], m["frames"]) for m in per_sequence if key in m and "frames" in m]
        values = [(v, w) for v, w in pairs if not math.isnan(v)]
        if not pairs:
            pooled[key] = float(np.mean([m[key] for m in per_sequence if key in m]))
        elif values:
            pooled[key] = float(np.average([v for v, _ in values], weights=[w for _, w in values]))
        else:
            pooled[key] = math.nan
    return pooled


def _cell(metrics: dict[str, float], key: str, digits: int = 3) -> str:
    return format_metric(metrics.get(key, math.nan), digits)


def _history(client: MlflowClient, run_id: str, key: str) -> list[Any]:
    """A run's logged values of metric ``key``, in step order."""
    return sorted(client.get_metric_history(run_id, logged_name(key)), key=lambda m: m.step)


def plot_curves(runs: list[ArmRun], uri: str, path: Path) -> None:
    """Validation 5-frame ATE, yaw gain, stride-2 step ratio, depth abs rel, depth variation
    and photometric loss over training steps, one line per run (runs trained before a metric
    existed have no line in its panel)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    client = MlflowClient(tracking_uri=uri)
    figure = Figure(figsize=(24.0, 4.5), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, 6)
    for key, ax, label in (
        ("val_ate5_mean", axes[0], "validation ATE, 5 frames (m)"),
        ("val_yaw_gain", axes[1], "validation yaw gain (1: full turns, 0: none)"),
        (STRIDE2_RATIO, axes[2], "validation stride-2 step ratio (1: read off one image)"),
        ("val_abs_rel", axes[3], "validation depth abs rel"),
        (DEPTH_VARIATION, axes[4], "validation inverse-depth variation (std/mean)"),
        ("val_photometric", axes[5], "validation photometric loss"),
    ):
        for run in runs:
            history = _history(client, run.run_id, key)
            if history:
                ax.plot([m.step for m in history], [m.value for m in history], marker="o",
                        markersize=3, label=f"{run.name} ({run.steps})")  # fmt: skip
        ax.set(xlabel="step", ylabel=label)
        ax.grid(alpha=0.3)
    # The same validation chains under a constant straight-ahead step: the line to get below.
    straight = (
        client.get_metric_history(runs[0].run_id, logged_name("val_ate5_straight")) if runs else []
    )
    if straight:
        axes[0].axhline(straight[-1].value, color="0.4", linestyle="--", linewidth=1,
                        label="constant straight-ahead")  # fmt: skip
    axes[1].axhline(1.0, color="0.4", linestyle="--", linewidth=1, label="the true turns")
    axes[1].legend(fontsize=7)
    truth = [h for run in runs for h in _history(client, run.run_id, f"{STRIDE2_RATIO}_true")]
    if truth:
        axes[2].axhline(truth[-1].value, color="0.4", linestyle="--", linewidth=1,
                        label="the true ratio")  # fmt: skip
        axes[2].legend(fontsize=7)
    axes[4].axhline(FLAT_DEPTH_CV, color="0.4", linestyle="--", linewidth=1,
                    label="below: a flat depth map")  # fmt: skip
    axes[4].legend(fontsize=7)
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=7)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)


def _pose_verdict(label: str, model: dict[str, float], straight: dict[str, float],
                  zero: dict[str, float]) -> str:  # fmt: skip
    """One sentence: does the model beat both motion baselines on test 5-frame ATE?"""
    beats = model["ate5_mean"] < min(straight["ate5_mean"], zero["ate5_mean"])
    return (
        f"- Pose, {label}: {'beats' if beats else 'does NOT beat'} both motion baselines on "
        f"test 5-frame ATE ({_cell(model, 'ate5_mean', 4)} m vs straight-ahead "
        f"{_cell(straight, 'ate5_mean', 4)} m, zero motion {_cell(zero, 'ate5_mean', 4)} m; "
        f"{model['ate5_mean'] / straight['ate5_mean']:.2f}x the straight-ahead error; r_rel "
        f"{_cell(model, 'r_rel_snippet', 1)} vs {_cell(straight, 'r_rel_snippet', 1)} deg/100 m). "
        + (
            "Its predictions do not vary from frame to frame (yaw and step correlation 0): a "
            "constant motion, not odometry."
            if model["yaw_corr"] == 0.0 and model["step_corr"] == 0.0
            else f"Per-frame turns follow the ground truth with correlation "
            f"{_cell(model, 'yaw_corr', 2)} at {_cell(model, 'yaw_gain', 2)} of their size, step "
            f"lengths with correlation {_cell(model, 'step_corr', 2)} (0: a constant motion)."
        )
    )


def _flat_depth_verdict(runs: list[ArmRun], uri: str) -> str:
    """Which runs ended with a flat depth map (last validation's variation below the mark)."""
    client = MlflowClient(tracking_uri=uri)
    flat = []
    for run in runs:
        history = _history(client, run.run_id, DEPTH_VARIATION)
        if history and history[-1].value < FLAT_DEPTH_CV:
            flat.append(f"{run.name} ({run.steps} steps, {history[-1].value:.2f})")
    if not flat:
        return (f"- Depth structure: no run ended with a flat depth map (validation "
                f"inverse-depth variation below {FLAT_DEPTH_CV:g}).")  # fmt: skip
    return (f"- Depth COLLAPSED to a flat map (validation inverse-depth variation below "
            f"{FLAT_DEPTH_CV:g}) in: {'; '.join(flat)}.")  # fmt: skip


def _row(name: str, steps: str, test: dict[str, float], train: dict[str, float] | None) -> str:
    train_ate = _cell(train, "ate5_mean", 4) if train is not None else "-"
    train_depth = _cell(train, "depth_abs_rel") if train is not None else "-"
    return (
        f"| {name} | {steps} | {_cell(test, 'ate5_mean', 4)} | {_cell(test, 'ate3_mean', 4)} | "
        f"{_cell(test, 't_rel_snippet', 1)} | {_cell(test, 'r_rel_snippet', 2)} | "
        f"{_cell(test, 'yaw_corr', 2)} | {_cell(test, 'yaw_gain', 2)} | "
        f"{_cell(test, 'step_corr', 2)} | {_cell(test, 'static_t_share', 2)} | "
        f"{_cell(test, 'stride2_step_ratio', 2)} | "
        f"{_cell(test, 'depth_abs_rel')} | {_cell(test, 'depth_a1')} | {train_ate} | "
        f"{train_depth} |"
    )


MIRRORED = "mirror-averaged pose at test time"  # SfMModel.predict_pose(mirror_average=True)
TRAINED_WEIGHTS = "trained weights, not their average"  # optim.weight_average_decay

HEADER = [
    "| model | steps | test ATE5 (m) | test ATE3 (m) | test t_rel % (snippet) | "
    "test r_rel deg/100m (snippet) | test yaw corr | test yaw gain | test step corr | "
    "test static share | test stride-2 ratio | test depth abs rel | test delta<1.25 | "
    "train ATE5 (m) | train depth abs rel |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
]


def benchmark_learning(
    quick: bool,
    steps: int | None,
    arm_steps: int | None,
    sweep_steps: int = 0,
    train_worlds: int | None = None,
    overrides: tuple[str, ...] = (),
    main_runs: dict[int | None, str] | None = None,
    reuse: dict[str, str] | None = None,
    seeds: tuple[int, ...] = (),
) -> str:
    """Train, score and tabulate; ``overrides`` (``key=value``) apply to every run alike.

    ``seeds``: train the main arm once per seed (its rows, a mean row and a per-metric count
    of the seeds that beat the straight-ahead baseline); the ablation and sweep arms take the
    first. Empty: one main run at the config's seed. ``main_runs``: mlflow run ids of earlier
    main runs on the same data by seed (key None without ``seeds``), scored instead of
    training the main arm again at those seeds (e.g. after the scoring of a long run failed,
    or to add a seed); the other seeds are trained. ``reuse``: the same for ablation and
    sweep arms, by arm name (``ARMS`` and ``SWEEP`` keys). A reused run must have been
    trained with the config this invocation would train it with."""
    reused_arms = dict(reuse or {})
    unknown = set(reused_arms) - set(ARMS) - set(SWEEP)
    if unknown:
        raise ValueError(f"no arm named {sorted(unknown)}; arms: {[*ARMS, *SWEEP]}")
    if seeds and any(o.split("=", 1)[0].strip() == "seed" for o in overrides):
        raise ValueError("give the seeds with --seeds or with --set seed=N, not both")
    main_runs = dict(main_runs or {})
    allowed_seeds = set(seeds) if seeds else {None}
    if set(main_runs) - allowed_seeds:
        raise ValueError(
            f"--main-run for seeds {sorted(map(str, set(main_runs) - allowed_seeds))} with "
            f"--seeds {list(seeds)}: with --seeds give SEED=RUN_ID for some of them, without "
            "--seeds one RUN_ID"
        )
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds repeat: {list(seeds)}")
    main_steps = steps or (150 if quick else MAIN_STEPS)
    arm_steps = (150 if quick else MAIN_STEPS) if arm_steps is None else arm_steps
    started = time.monotonic()
    uri = tracking.resolve_tracking_uri(None)
    tracking.init_store(uri)
    train_names = [f"{i:02d}" for i in range(2)]
    # The arms take the first seed; the main arm one run per seed.
    common = list(overrides) + ([f"seed={seeds[0]}"] if seeds else [])
    main_seeds: list[int | None] = list(seeds) or [None]
    with tempfile.TemporaryDirectory(prefix="bench_learning_") as tmp:
        root = Path(tmp)
        size = data_size(quick, train_worlds or TRAIN_WORLDS)
        data = make_data(root, size)

        def scores(checkpoint: str, **how: bool) -> tuple[dict, dict]:
            test = score_model(checkpoint, data["test"], **how)
            train = score_model(checkpoint, data["train"], train_names, **how)
            return test, train

        trained: dict[tuple[str, ...], tuple[ArmRun, dict, dict]] = {}

        def run(name: str, arm_overrides: list[str], budget: int, base: list[str] | None = None,
                reuse_id: str | None = None) -> Scores:  # fmt: skip
            base = common if base is None else base
            reuse_id = reuse_id or reused_arms.get(name)
            if reuse_id is not None:
                arm = reuse_arm(name, reuse_id, [*base, *arm_overrides], data, root, uri)
                # Registered like a trained run, so an arm with the same command (the paper
                # arm at a reused main run's seed) is scored from it too.
                settings = run_overrides(arm.steps, data["shards"], [*base, *arm_overrides])
                trained[(str(arm.steps), *settings)] = (arm, *scores(arm.checkpoint))
                return trained[(str(arm.steps), *settings)]
            settings = run_overrides(budget, data["shards"], [*base, *arm_overrides])
            command = (str(budget), *settings)
            if command in trained:  # the same command trains the same weights (seeded)
                arm, test, train = trained[command]
                print(f"  {name}: the same run as {arm.name}", file=sys.stderr, flush=True)
                return dataclasses.replace(arm, name=name), test, train
            arm = train_arm(name, settings, data, budget, root, uri)
            trained[command] = (arm, *scores(arm.checkpoint))
            return trained[command]

        paper = "two-stream + patches (paper)"
        mains = []
        for seed in main_seeds:
            name = paper if seed is None else f"{paper}, seed {seed}"
            base = list(overrides) + ([] if seed is None else [f"seed={seed}"])
            main = run(name, ARMS[paper], main_steps, base, reuse_id=main_runs.get(seed))
            if main[0].steps != main_steps:  # the rows and the mean share one step count
                raise ValueError(
                    f"mlflow run {main[0].run_id} trained {main[0].steps} steps; the main "
                    f"runs of this invocation train {main_steps} (--steps)"
                )
            mains.append(score_main(main, seed, scores))
        ablation = [run(n, o, arm_steps) for n, o in ARMS.items()] if arm_steps > 0 else []
        swept = [run(n, o, sweep_steps) for n, o in SWEEP.items()] if sweep_steps > 0 else []
        baselines = score_baselines(data["test"])
        train_baselines = score_baselines(data["train"], train_names)
    minutes = (time.monotonic() - started) / 60
    runs = _distinct_runs([m.last[0] for m in mains] + [r[0] for r in ablation + swept])
    optim = load_config("cpu", overrides=common).optim
    main_minutes = " / ".join(f"{m.last[0].minutes:.0f}" for m in mains)

    lines = [
        f"Budgets: main run {main_steps} steps ({main_minutes} min"
        + (
            "; trained by an earlier invocation: "
            + ", ".join(
                f"mlflow run {run_id}" + ("" if seed is None else f" (seed {seed})")
                for seed, run_id in main_runs.items()
            )
            if main_runs
            else ""
        )
        + ")"
        + (f" once per seed ({', '.join(map(str, seeds))})" if len(seeds) > 1 else "")
        + (f", ablation arms {arm_steps} steps each" if ablation else ", no ablation")
        + (f", sweep arms {sweep_steps} steps each" if swept else "")
        + (f" (arms at seed {seeds[0]})" if len(seeds) > 1 and (ablation or swept) else "")
        + f"; `cpu` preset (lr {optim.lr_depth:g} depth / {optim.lr_pose:g} pose "
        + lr_schedule_text(optim.lr_gamma)
        + ", smoothness 1e-3, GroupNorm in the depth net and the pose towers, "
        f"whole-sample mirror p = 0.5, weight average decay {optim.weight_average_decay:g}"
        + "".join(f", {o}" for o in (overrides if len(seeds) > 1 else common))
        + f"), {size.train_worlds} "
        "training worlds, 2 Ray Train workers, batch 4, "
        f"{SIZE}x{SIZE}; {minutes:.0f} min in all on this machine"
        + (" (`--quick`: a plumbing check, not the proof)" if quick else "")
        + f". Test: 2 held-out worlds on the first {size.test_frames} frames of the KITTI 09 and "
        f"10 paths; train: 2 of the training worlds ({size.train_frames} frames of the 00/02 "
        "paths). Snippet ATE "
        "per the SfMLearner protocol (per-snippet least-squares scale); t_rel/r_rel over "
        "100-800 m segments after the iterative snippet scaling. Stride-2 ratio: the step "
        "the pose net predicts for frames two apart over its step for consecutive ones (1 for "
        "a net that reads the step off the first image; the test worlds' true ratio is "
        f"{_cell(mains[0].last[1], 'stride2_step_ratio_true', 2)})."
        + (
            " Arms trained by an earlier invocation and scored here from their mlflow runs: "
            + "; ".join(f"{name} {run_id}" for name, run_id in reused_arms.items())
            + "."
            if reused_arms
            else ""
        ),
        "",
        "### The learned model against the baselines",
        "",
        *HEADER,
    ]
    for scored in mains:
        lines += scored.rows(main_steps)
    if len(mains) > 1:
        mean_test = _mean_metrics([m.last[1] for m in mains])
        mean_train = _mean_metrics([m.last[2] for m in mains])
        lines.append(_row(f"**{paper}, last, mean of {len(mains)} seeds**", str(main_steps),
                          mean_test, mean_train))  # fmt: skip
    for name, metrics in baselines.items():
        lines.append(_row(f"baseline: {name}", "-", metrics, train_baselines[name]))
    if ablation:
        lines += ["", "### Ablation (the paper's Table 4), same budget per arm", "", *HEADER]
        lines += [_row(arm.name, str(arm.steps), test, train) for arm, test, train in ablation]
    if swept:
        lines += ["", "### Augmentation sweep (reduced budget)", "", *HEADER]
        lines += [_row(arm.name, str(arm.steps), test, train) for arm, test, train in swept]

    straight, zero = baselines["constant straight-ahead"], baselines["zero motion"]
    lines.append("")
    for scored in mains:
        for label, scores_ in scored.verdicts():
            lines.append(_pose_verdict(label, scores_, straight, zero))
    if len(mains) > 1:
        lines.append(_seeds_verdict([m.last[1] for m in mains], straight))
    lines += [_depth_verdict(m.last[0].name, m.last[1], baselines["constant depth"])
              for m in mains]  # fmt: skip
    lines += [
        _flat_depth_verdict(runs, uri),
        f"- Learning curves (validation on a held-out training world, every tenth of each "
        f"run): `docs/{CURVES_PNG.name}`, and the runs themselves in mlflow experiment "
        f"`{EXPERIMENT}`.",
        "",
        f"![learning curves]({CURVES_PNG.relative_to(REPO).as_posix()})",
    ]
    table = "\n".join(lines)
    plot_curves(runs, uri, CURVES_PNG)
    logged = [item for m in mains for item in m.logged()]
    _log_summary(uri, table, runs, logged, ablation + swept, baselines)
    return table


Scores = tuple[ArmRun, dict[str, float], dict[str, float]]  # a run, its test and train metrics


@dataclass(frozen=True)
class MainScores:
    """One main run scored four ways: its last checkpoint as trained, with mirror-averaged
    pose, with its trained (not averaged) weights, and its best-validation-loss checkpoint."""

    seed: int | None  # None: the config's seed (no --seeds)
    last: Scores
    mirrored: Scores
    trained: Scores | None  # None: the checkpoint keeps no weight average
    best: Scores | None  # None: the best checkpoint is the last

    def rows(self, steps: int) -> list[str]:
        arm = self.last[0]
        rows = [_row(f"**{arm.name}**, last", str(steps), *self.last[1:]),
                _row(f"{arm.name}, last, {MIRRORED}", str(steps), *self.mirrored[1:])]  # fmt: skip
        if self.trained is not None:
            rows.append(_row(f"{arm.name}, last, {TRAINED_WEIGHTS}", str(steps), *self.trained[1:]))
        if self.best is not None:
            rows.append(_row(f"{arm.name}, best val loss", f"<={steps}", *self.best[1:]))
        return rows

    def verdicts(self) -> list[tuple[str, dict[str, float]]]:
        where = "" if self.seed is None else f"seed {self.seed}, "
        verdicts = [(f"{where}last checkpoint", self.last[1]),
                    (f"{where}last checkpoint, {MIRRORED}", self.mirrored[1])]  # fmt: skip
        if self.trained is not None:
            verdicts.append((f"{where}last checkpoint, {TRAINED_WEIGHTS}", self.trained[1]))
        if self.best is not None:
            verdicts.append((f"{where}best-validation-loss checkpoint", self.best[1]))
        return verdicts

    def logged(self) -> list[tuple[str, Scores]]:
        """(metric prefix, scores) for the summary run."""
        prefix = "main" if self.seed is None else f"main.seed{self.seed}"
        logged = [(prefix, self.last), (f"{prefix}_mirrored", self.mirrored)]
        if self.trained is not None:
            logged.append((f"{prefix}_trained_weights", self.trained))
        return logged


def score_main(
    main: Scores, seed: int | None, scores: Callable[..., tuple[dict, dict]]
) -> MainScores:
    arm = main[0]
    best = None if arm.best_checkpoint == arm.checkpoint else (arm, *scores(arm.best_checkpoint))
    mirrored = (arm, *scores(arm.checkpoint, mirror_average=True))
    # The same checkpoint without its weight average, when training kept one.
    has_average = AVERAGE_KEY in load_checkpoint(arm.checkpoint)
    trained = (arm, *scores(arm.checkpoint, averaged=False)) if has_average else None
    return MainScores(seed, main, mirrored, trained, best)


def _distinct_runs(runs: list[ArmRun]) -> list[ArmRun]:
    """``runs`` without repeats of one mlflow run (an arm that is the main run at its seed)."""
    by_id: dict[str, ArmRun] = {}
    for run in runs:
        by_id.setdefault(run.run_id, run)
    return list(by_id.values())


def _mean_metrics(per_run: list[dict[str, float]]) -> dict[str, float]:
    """Mean over runs of each metric that every run has (NaN where any run's is NaN)."""
    keys = set.intersection(*(set(m) for m in per_run))
    return {key: float(np.mean([m[key] for m in per_run])) for key in keys}


# The pose errors a learned model must beat the straight-ahead baseline on, for every seed.
SEED_METRICS = (("ate5_mean", "ATE5"), ("ate3_mean", "ATE3"), ("t_rel_snippet", "t_rel"),
                ("r_rel_snippet", "r_rel"))  # fmt: skip


def _seeds_verdict(per_seed: list[dict[str, float]], straight: dict[str, float]) -> str:
    """Per pose metric: in how many seeds the last checkpoint beats straight-ahead, and the
    range of its ratio to straight-ahead."""
    parts = []
    for key, label in SEED_METRICS:
        ratios = [m.get(key, math.nan) / straight.get(key, math.nan) for m in per_seed]
        if any(math.isnan(ratio) for ratio in ratios):  # e.g. no 100 m segment to score
            parts.append(f"{label} not defined for every seed")
            continue
        wins = sum(ratio < 1.0 for ratio in ratios)
        parts.append(f"{label} in {wins} of {len(ratios)} ({min(ratios):.2f}x-{max(ratios):.2f}x)")
    return (
        "- Pose over the seeds, last checkpoint: beats the straight-ahead baseline on "
        + "; ".join(parts)
        + " (ratio: the model's error over the straight-ahead error)."
    )


def _depth_verdict(name: str, model: dict[str, float], constant: dict[str, float]) -> str:
    beats = model.get("depth_abs_rel", math.inf) < constant.get("depth_abs_rel", -math.inf)
    return (
        f"- Depth, {name}, last checkpoint: {'beats' if beats else 'does NOT beat'} the "
        f"constant-depth baseline (abs rel {_cell(model, 'depth_abs_rel')} vs "
        f"{_cell(constant, 'depth_abs_rel')})."
    )


def _log_summary(uri: str, table: str, runs: list[ArmRun], mains: list[tuple], arms: list[tuple],
                 baselines: dict[str, dict[str, float]]) -> None:  # fmt: skip
    """The tables, the figure and every score as one mlflow run beside the training runs."""
    tracker = tracking.Tracker(uri)
    tracker.start(EXPERIMENT, run_name="summary", tags={"benchmark": "learning"})
    metrics = {}
    for prefix, (arm, test, _) in mains + [(_slug(a[0].name), a) for a in arms]:
        for key in ("ate5_mean", "ate3_mean", "depth_abs_rel", "depth_a1"):
            if key in test and not math.isnan(test[key]):
                metrics[f"{prefix}.{arm.steps}.test_{key}"] = test[key]
    for name, values in baselines.items():
        for key in ("ate5_mean", "ate3_mean", "depth_abs_rel"):
            if key in values and not math.isnan(values[key]):
                metrics[f"baseline.{_slug(name)}.test_{key}"] = values[key]
    tracker.log_metrics(metrics, 0)
    tracker.set_tags({f"run.{_slug(r.name)}.{r.steps}": r.run_id for r in runs})
    with tempfile.TemporaryDirectory() as folder:
        Path(folder, "learning.md").write_text(table)
        Path(folder, CURVES_PNG.name).write_bytes(CURVES_PNG.read_bytes())
        tracker.log_artifacts(folder)
    tracker.end()
