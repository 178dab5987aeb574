"""The whole pipeline end to end on generated data, the way a user runs it (``make demo``).

    python jobs/demo.py [--scale 1] [--keep-ray]

1. Generates a synthetic fleet set (``sessions`` layout, stop-and-go drives, so dedup has
   work) and a KITTI-layout set whose camera paths come from real KITTI trajectories: train
   sequences from KITTI 00/02/05/08 paths, test sequences "09" and "10" from those paths.
2. Starts a local Ray head on 127.0.0.1 (``infra/local/ray_head.py``) and submits both ingests
   with ``ray job submit`` (each logged to mlflow).
3. Pre-trains with ``python jobs/pretrain.py --workers 2`` on the fleet shards (experiment
   ``pretrain-d1m``), then fine-tunes with ``python jobs/finetune.py --init-from <run id>`` on
   the KITTI-layout shards (``finetune-kitti``).
4. Evaluates the fine-tuned model on the test sequences with ``jobs/evaluate.py --run`` and
   prints the paper-style table, then the command that opens the mlflow dashboard.

Every command is printed before it runs. The Ray head it started is stopped at the end (also
on failure or Ctrl-C). Data goes to ``data/demo/``, runs to the default mlflow store
``data/mlflow/``. ``--scale N`` multiplies frames and steps (default 1: about 6 minutes on 2
cores). The demo shows the machinery; a model that beats the baselines needs the budget of
``jobs/benchmark.py learning``.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):
    # Run as `python jobs/NAME.py`: the repository root replaces jobs/ on sys.path, where
    # jobs/ingest.py would shadow the ingest package (see jobs/_bootstrap.py).
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from jobs._bootstrap import prepare_process

prepare_process()  # before anything imports ray

import argparse
import json
import os
import shlex
import shutil
import subprocess
import time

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


def synthesize(data: Path, scale: int) -> dict[str, Path]:
    frames = str(60 * scale)
    fleet, kitti, test = data / "fleet_src", data / "kitti_src", data / "kitti_test"
    for folder in (fleet, kitti, test):
        shutil.rmtree(folder, ignore_errors=True)
    common = ["--size", SIZE, "--quiet"]
    run([PY, "jobs/synth.py", "--layout", "sessions", "--out", str(fleet), "--sequences",
         str(6 * scale), "--frames", frames, "--seed", "1", *common])  # fmt: skip
    run([PY, "jobs/synth.py", "--layout", "kitti", "--out", str(kitti), "--sequences",
         str(4 * scale), "--frames", frames, "--path", "kitti", "--kitti-sequences",
         TRAIN_PATHS, "--seed", "2", *common])  # fmt: skip
    run([PY, "jobs/synth.py", "--layout", "kitti", "--out", str(test), "--sequences",
         str(len(TEST_PATHS)), "--frames", str(100 * scale), "--path", "kitti",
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
    """The run id a training job printed (``mlflow: run <id>; models ...``)."""
    for line in reversed(output.splitlines()):
        if line.startswith("mlflow: run "):
            return line.split()[2].rstrip(";")
    raise SystemExit("demo: the training job printed no mlflow run id")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--scale", type=int, default=1, help="multiplies frames and steps")
    p.add_argument("--keep-ray", action="store_true", help="leave the Ray head running")
    args = p.parse_args(argv)
    started = time.monotonic()
    from pipeline import tracking

    tracking_uri = tracking.resolve_tracking_uri()
    tracking.init_store(tracking_uri)
    DEMO_DATA.mkdir(parents=True, exist_ok=True)
    # A fresh demo every time: the same data would otherwise resume the finished runs
    # (stable run names), which is what a user's resubmission should do, not a demo.
    shutil.rmtree(DEMO_DATA / "runs", ignore_errors=True)
    sources = synthesize(DEMO_DATA, args.scale)
    fleet_shards, kitti_shards = DEMO_DATA / "fleet_shards", DEMO_DATA / "kitti_shards"
    run([PY, RAY_HEAD, "start"])
    head = json.loads(RAY_STATE.read_text())
    try:
        dashboard = head["dashboard_url"]
        submit_ingest(dashboard, "sessions", sources["fleet"], fleet_shards, "session_0005",
                      tracking_uri)  # fmt: skip
        submit_ingest(dashboard, "kitti-odometry", sources["kitti"], kitti_shards, "03",
                      tracking_uri)  # fmt: skip
        cluster = {"RAY_ADDRESS": head["gcs_address"], "MLFLOW_TRACKING_URI": tracking_uri}
        storage = str(DEMO_DATA / "runs")
        pretrain = run([PY, "jobs/pretrain.py", "--workers", "2", "--shards", str(fleet_shards),
                        "--max-steps", str(300 * args.scale), "--storage", storage],
                       env=cluster)  # fmt: skip
        pretrain_run = last_run_id(pretrain)
        finetune = run([PY, "jobs/finetune.py", "--workers", "2", "--shards", str(kitti_shards),
                        "--init-from", pretrain_run, "--max-steps", str(150 * args.scale),
                        "--storage", storage], env=cluster)  # fmt: skip
        finetune_run = last_run_id(finetune)
    finally:
        if not args.keep_ray:
            run([PY, RAY_HEAD, "stop"])
    run([PY, "jobs/evaluate.py", "--run", finetune_run, "--kitti-odometry",
         str(sources["test"]), "--sequences", *TEST_PATHS, "--depth-crop", "none",
         "--out", str(DEMO_DATA / "eval")], env={"MLFLOW_TRACKING_URI": tracking_uri})  # fmt: skip
    minutes = (time.monotonic() - started) / 60
    print(
        f"\ndemo finished in {minutes:.1f} min: pre-train run {pretrain_run}, fine-tune run "
        f"{finetune_run}; open the dashboard with\n  {tracking.dashboard_command(tracking_uri)}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
