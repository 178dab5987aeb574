"""The demo behind ``jobs/demo.py`` (``make demo``): synthetic data, a local Ray head, both
ingests, pre-training, fine-tuning and the evaluation, each as the command a user would type.

What it runs and in what order is in the job's docstring. Every command is echoed before it
runs; one that fails ends the demo with a line naming its exit code. The Ray head it starts
is stopped at the end, also on failure or Ctrl-C, unless ``--keep-ray``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline.job_output import job_result

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
RAY = str(Path(sys.executable).with_name("ray"))  # the CLI of the Ray this Python has
RAY_HEAD = "infra/local/ray_head.py"
RAY_STATE = REPO / "data" / "local" / "ray" / "ray-head.json"  # what ray_head.py start writes
DEMO_DATA = REPO / "data" / "demo"
TRAIN_PATHS = "00,02,05,08"  # KITTI trajectories the KITTI-layout train sequences follow
TEST_PATHS = ("09", "10")  # and the test sequences, named like the KITTI test sequences
SIZE = "128x128"


def run(command: list[str], env: dict[str, str] | None = None) -> str:
    """Run and echo a command; return its stdout (stderr streams to the terminal)."""
    print(f"\n$ {shlex.join(command)}", flush=True)
    result = subprocess.run(
        command,
        cwd=REPO,
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        text=True,
        check=False,
    )
    print(result.stdout, end="", flush=True)
    if result.returncode != 0:
        raise SystemExit(f"demo: command failed with exit code {result.returncode}")
    return result.stdout


@dataclass(frozen=True)
class Size:
    """How big a demo is: frames per synthetic sequence and training steps."""

    sequences: int  # multiplies the number of synthetic sequences
    frames: int
    test_frames: int
    pretrain_steps: int
    finetune_steps: int
    extra: tuple[str, ...] = ()  # --set overrides of both training jobs


def demo_size(scale: int, quick: bool) -> Size:
    if quick:  # every stage and every logged kind of thing, in the fewest steps
        every = ("--set", "schedule.image_every=4", "--set", "schedule.checkpoint_every=6")
        return Size(1, frames=16, test_frames=24, pretrain_steps=12, finetune_steps=8, extra=every)
    return Size(scale, 60 * scale, 100 * scale, 300 * scale, 150 * scale)


def synthesize(data: Path, size: Size) -> dict[str, Path]:
    frames = str(size.frames)
    fleet, kitti, test = data / "fleet_src", data / "kitti_src", data / "kitti_test"
    for folder in (fleet, kitti, test):
        shutil.rmtree(folder, ignore_errors=True)
    common = ["--size", SIZE, "--quiet"]
    scale = size.sequences
    run([PY, "jobs/synth.py", "--layout", "sessions", "--out", str(fleet), "--sequences",
         str(6 * scale), "--frames", frames, "--seed", "1", *common])  # fmt: skip
    run([PY, "jobs/synth.py", "--layout", "kitti", "--out", str(kitti), "--sequences",
         str(4 * scale), "--frames", frames, "--path", "kitti", "--kitti-sequences",
         TRAIN_PATHS, "--seed", "2", *common])  # fmt: skip
    run([PY, "jobs/synth.py", "--layout", "kitti", "--out", str(test), "--sequences",
         str(len(TEST_PATHS)), "--frames", str(size.test_frames), "--path", "kitti",
         "--kitti-sequences", ",".join(TEST_PATHS), "--kitti-start", "200", "--seed", "3",
         *common])  # fmt: skip
    # The generator numbers its output sequences 00, 01, ...; name the test ones after the
    # KITTI sequences whose paths they follow, so the table reads like the paper's.
    for index, name in enumerate(TEST_PATHS):
        (test / "sequences" / f"{index:02d}").rename(test / "sequences" / name)
        (test / "poses" / f"{index:02d}.txt").rename(test / "poses" / f"{name}.txt")
    return {"fleet": fleet, "kitti": kitti, "test": test}


def submit_ingest(
    dashboard: str, source: str, src: Path, out: Path, val: str, tracking_uri: str
) -> None:
    shutil.rmtree(out, ignore_errors=True)
    runtime_env = {
        "excludes": [".git"],  # the working dir is uploaded; data/ and .venv are git-ignored
        "env_vars": {"MLFLOW_TRACKING_URI": tracking_uri},
    }
    run([
        RAY, "job", "submit", "--address", dashboard,
        "--working-dir", ".", "--runtime-env-json", json.dumps(runtime_env), "--",
        PY, "jobs/ingest.py", "--source", source, "--input", str(src), "--out", str(out),
        "--shard-samples", "32", "--val-sessions", val,
    ])  # fmt: skip


def last_run_id(output: str) -> str:
    """The run id a training job printed."""
    run_id = job_result(output).get("run_id")
    if run_id is None:
        raise SystemExit("demo: the training job printed no mlflow run id")
    return run_id


def run_demo(args: argparse.Namespace) -> int:
    """Run the whole demo for the parsed arguments of ``jobs/demo.py``; return the exit status."""
    data = args.data.resolve()
    size = demo_size(args.scale, args.quick)
    # The head's state (PID, addresses) where infra/local/ray_head.py finds it by default,
    # unless the demo runs in a folder of its own (tests).
    ray_state = RAY_STATE.parent if args.data == DEMO_DATA else data / "ray"
    head_args = ["--state-dir", str(ray_state), "--port", str(args.ray_port),
                 "--dashboard-port", str(args.dashboard_port),
                 "--agent-port", str(args.agent_port)]  # fmt: skip
    started = time.monotonic()
    from pipeline import tracking

    tracking_uri = tracking.resolve_tracking_uri()
    tracking.init_store(tracking_uri)
    data.mkdir(parents=True, exist_ok=True)
    # A fresh demo every time: the same data would otherwise resume the finished runs
    # (stable run names), which is what a user's resubmission should do, not a demo.
    shutil.rmtree(data / "runs", ignore_errors=True)
    sources = synthesize(data, size)
    fleet_shards, kitti_shards = data / "fleet_shards", data / "kitti_shards"
    run([PY, RAY_HEAD, "start", *head_args])
    head = json.loads((ray_state / RAY_STATE.name).read_text())
    try:
        dashboard = head["dashboard_url"]
        submit_ingest(dashboard, "sessions", sources["fleet"], fleet_shards, "session_0005",
                      tracking_uri)  # fmt: skip
        submit_ingest(dashboard, "kitti-odometry", sources["kitti"], kitti_shards, "03",
                      tracking_uri)  # fmt: skip
        cluster = {"RAY_ADDRESS": head["gcs_address"], "MLFLOW_TRACKING_URI": tracking_uri}
        storage = str(data / "runs")
        pretrain = run([PY, "jobs/pretrain.py", "--workers", "2", "--shards", str(fleet_shards),
                        "--max-steps", str(size.pretrain_steps), "--storage", storage,
                        *size.extra], env=cluster)  # fmt: skip
        pretrain_run = last_run_id(pretrain)
        finetune = run([PY, "jobs/finetune.py", "--workers", "2", "--shards", str(kitti_shards),
                        "--init-from", pretrain_run, "--max-steps", str(size.finetune_steps),
                        "--storage", storage, *size.extra], env=cluster)  # fmt: skip
        finetune_run = last_run_id(finetune)
    finally:
        if not args.keep_ray:
            run([PY, RAY_HEAD, "stop", "--state-dir", str(ray_state)])
    run([PY, "jobs/evaluate.py", "--run", finetune_run, "--kitti-odometry",
         str(sources["test"]), "--sequences", *TEST_PATHS, "--depth-crop", "none",
         "--out", str(data / "eval")], env={"MLFLOW_TRACKING_URI": tracking_uri})  # fmt: skip
    minutes = (time.monotonic() - started) / 60
    print(
        f"\ndemo finished in {minutes:.1f} min: pre-train run {pretrain_run}, fine-tune run "
        f"{finetune_run}; open the dashboard with\n  {tracking.dashboard_command(tracking_uri)}"
    )
    return 0
