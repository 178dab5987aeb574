"""Does it learn? The two-stream model against honest baselines, and the paper's ablation.

    python jobs/benchmark.py learning [--quick] [--steps N] [--sweep]

Data (generated, nothing downloaded): KITTI-layout synthetic sequences, each its own world,
whose camera paths follow real KITTI trajectories: training worlds on the paths of KITTI
00/02/05/08, held-out test worlds on 09 and 10 (different worlds, different paths). Every arm
trains with ``jobs/pretrain.py --workers 2`` (Ray Train, DDP, the ``cpu`` preset unless
overridden) for the same number of steps, logged to mlflow like any job, and is scored by the
evaluation code of ``jobs/evaluate.py --run`` on the test sequences and on two training
sequences (train vs test, the paper's Table 4 layout).

Baselines, scored by the same code: zero motion; a constant straight-ahead step (strong under
the per-snippet scale alignment of snippet ATE); a constant depth (median scaled).

Arms: two-stream and RGB-only pose nets, each with and without the noise-patch augmentation;
``--sweep`` adds the paper's augmentation sweep (coverage 10-80 %, patch sizes) on a third of
the budget.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ingest.run import ingest_sequential
from ingest.session import IngestOptions
from ingest.sources import read_session
from ingest.synthetic import SynthConfig, write_dataset
from jobs.evaluate_model import JPEG_QUALITY, eval_frame, sequence_refs
from pipeline import tracking
from pipeline.evaluation import evaluate_sequence, mean_depth_metrics, score_trajectory
from pipeline.inference import load_model
from pipeline.metrics import depth_errors, format_metric

REPO = Path(__file__).resolve().parents[1]
TRAIN_PATHS, TEST_PATHS = ("00", "02", "05", "08"), ("09", "10")
SIZE = 128
STRAIGHT_STEP = np.diag([1.0, 1.0, 1.0, 1.0])
STRAIGHT_STEP[2, 3] = -1.0  # T_{t+1}_t of driving forward along +z: points move towards -z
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


def make_data(root: Path, quick: bool) -> dict[str, Path]:
    frames, worlds = (60, 4) if quick else (120, 12)
    train_src, test_src = root / "train_src", root / "test_src"
    for out, paths, count, seed, start in (
        (train_src, TRAIN_PATHS, worlds, 11, 0),
        (test_src, TEST_PATHS, len(TEST_PATHS), 12, 300),
    ):
        write_dataset(
            SynthConfig(
                num_sequences=count,
                num_frames=frames,
                width=SIZE,
                height=SIZE,
                seed=seed,
                path="kitti",
                kitti_sequences=paths,
                kitti_start=start,
            ),
            "kitti",
            out,
            workers=2,
        )
    last_train = f"{worlds - 1:02d}"
    options = IngestOptions(max_samples_per_shard=32, val_fraction=0.0, val_sessions=(last_train,))
    ingest_sequential("kitti-odometry", train_src, str(root / "shards"), options)
    return {"train": train_src, "test": test_src, "shards": root / "shards"}


def train_arm(name: str, overrides: list[str], data: dict[str, Path], steps: int,
              root: Path, uri: str) -> str:  # fmt: skip
    """Run ``jobs/pretrain.py`` for one arm; return its final checkpoint folder."""
    command = [sys.executable, str(REPO / "jobs" / "pretrain.py"), "--workers", "2",
               "--shards", str(data["shards"]), "--max-steps", str(steps), "--storage",
               str(root / "runs"), "--experiment", "learning-benchmark", "--data", "kitti",
               "--mlflow-uri", uri, "--set", f"schedule.checkpoint_every={max(steps // 4, 1)}",
               *[item for o in overrides for item in ("--set", o)]]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    started = time.monotonic()
    result = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"arm {name!r} failed:\n{result.stderr[-3000:]}")
    print(f"  {name}: {steps} steps in {time.monotonic() - started:.0f} s", file=sys.stderr)
    line = next(x for x in result.stdout.splitlines() if x.startswith("checkpoint: "))
    return line.removeprefix("checkpoint: ")


def score_model(checkpoint: str, root: Path, names: list[str] | None = None) -> dict[str, float]:
    model, cfg = load_model(checkpoint)
    results = [
        evaluate_sequence(
            model,
            cfg,
            ref.name,
            map(eval_frame, read_session(ref, jpeg_quality=JPEG_QUALITY)),
            batch_size=16,
            depth_crop="none",
        )
        for ref in sequence_refs("kitti-odometry", str(root), names or [])
    ]
    return _pool([r.metrics() for r in results])


def score_baselines(root: Path) -> dict[str, dict[str, float]]:
    zero, straight, depth_rows = [], [], []
    for ref in sequence_refs("kitti-odometry", str(root), []):
        frames = [eval_frame(record) for record in read_session(ref, jpeg_quality=JPEG_QUALITY)]
        gt = np.stack([f.pose for f in frames])
        for store, step in ((zero, np.eye(4)), (straight, STRAIGHT_STEP)):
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


def benchmark_learning(quick: bool, steps: int | None, sweep: bool) -> str:
    steps = steps or (150 if quick else 3000)
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench_learning_") as tmp:
        root = Path(tmp)
        uri = f"sqlite:///{root / 'mlflow.db'}"
        uri = os.environ.get("MLFLOW_TRACKING_URI", uri)
        tracking.init_store(uri)
        data = make_data(root, quick)
        arms = dict(ARMS)
        if sweep:
            arms |= SWEEP
        rows = []
        for name, overrides in arms.items():
            arm_steps = steps if name in ARMS else max(steps // 3, 1)
            checkpoint = train_arm(name, overrides, data, arm_steps, root, uri)
            train_names = [f"{i:02d}" for i in range(2)]
            rows.append((name, arm_steps, score_model(checkpoint, data["test"]),
                         score_model(checkpoint, data["train"], train_names)))  # fmt: skip
        baselines = score_baselines(data["test"])
    minutes = (time.monotonic() - started) / 60
    lines = [
        f"Budget: {steps} steps per ablation arm (`cpu` preset, 2 Ray Train workers, batch 4, "
        f"{SIZE}x{SIZE}), {minutes:.0f} min in all on this machine"
        + (" (`--quick`: a plumbing check, not the proof)" if quick else "")
        + ". Test: 2 held-out worlds on KITTI 09/10 paths; train: 2 training worlds.",
        "",
        "| model | steps | test ATE5 (m) | test ATE3 (m) | test t_rel % (snippet) | "
        "test depth abs rel | test delta<1.25 | train ATE5 (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, arm_steps, test, train in rows:
        lines.append(
            f"| {name} | {arm_steps} | {_cell(test, 'ate5_mean', 4)} | "
            f"{_cell(test, 'ate3_mean', 4)} | {_cell(test, 't_rel_snippet', 1)} | "
            f"{_cell(test, 'depth_abs_rel')} | {_cell(test, 'depth_a1')} | "
            f"{_cell(train, 'ate5_mean', 4)} |"
        )
    for name, metrics in baselines.items():
        lines.append(
            f"| baseline: {name} | - | {_cell(metrics, 'ate5_mean', 4)} | "
            f"{_cell(metrics, 'ate3_mean', 4)} | {_cell(metrics, 't_rel_snippet', 1)} | "
            f"{_cell(metrics, 'depth_abs_rel')} | {_cell(metrics, 'depth_a1')} | - |"
        )
    paper = rows[0][2]
    straight = baselines["constant straight-ahead"]
    beats = paper["ate5_mean"] < straight["ate5_mean"] and paper["ate5_mean"] < baselines[
        "zero motion"]["ate5_mean"]  # fmt: skip
    depth_beats = paper.get("depth_abs_rel", math.inf) < baselines["constant depth"].get(
        "depth_abs_rel", -math.inf)  # fmt: skip
    lines += [
        "",
        f"- Pose: the paper's model {'beats' if beats else 'does NOT beat'} both motion "
        f"baselines on test 5-frame ATE ({_cell(paper, 'ate5_mean', 4)} m vs straight-ahead "
        f"{_cell(straight, 'ate5_mean', 4)} m).",
        f"- Depth: {'beats' if depth_beats else 'does NOT beat'} the constant-depth baseline "
        f"(abs rel {_cell(paper, 'depth_abs_rel')} vs "
        f"{_cell(baselines['constant depth'], 'depth_abs_rel')}).",
    ]
    return "\n".join(lines)
