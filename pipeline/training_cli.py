"""The command line of the training jobs (``jobs/pretrain.py``, ``jobs/finetune.py``).

Parsing comes first and imports nothing heavy, so ``--help`` and a bad flag answer in about a
second; the job itself (``pipeline.training_job``: torch, Ray, mlflow) is imported only to run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline import cli
from pipeline.cli import at_least, positive
from pipeline.config import PRESETS

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_STORAGE = REPO_ROOT / "data" / "runs"
EXIT_INTERRUPTED = 130  # 128 + SIGINT
DEFAULT_SHARDS = {"pretrain": REPO_ROOT / "data" / "shards" / "d1m", "finetune": None}


def build_parser(stage: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=stage, description=description, formatter_class=cli.HelpFormatter
    )
    default_shards = DEFAULT_SHARDS[stage]
    p.add_argument(
        "--shards",
        required=default_shards is None,
        default=None if default_shards is None else str(default_shards),
        help="ingest output folder (summary.json + shards)",
    )
    p.add_argument("--workers", type=at_least(1), default=1, help="Ray Train workers (DDP ranks)")
    p.add_argument(
        "--gpus-per-worker",
        type=at_least(0, float),
        default=0.0,
        help="GPUs per worker; 0: CPU training with gloo",
    )
    p.add_argument(
        "--cpus-per-worker", type=positive, default=1.0, help="CPUs Ray reserves per worker"
    )
    p.add_argument(
        "--loader-workers",
        type=at_least(0),
        default=1,
        help="decoding processes per rank (0: inline)",
    )
    p.add_argument(
        "--max-steps", type=at_least(0), default=0, help="stop after N steps (0: all epochs)"
    )
    p.add_argument(
        "--preset",
        choices=["auto", *sorted(PRESETS)],
        default="auto",
        help="auto: 'paper' with GPUs, 'cpu' without",
    )
    p.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="FILE.toml",
        help="TOML file of config overrides over the preset (repeatable: later files override "
        "earlier ones); the recorded experiments are in infra/experiments/",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override, e.g. --set optim.lr_pose=2e-4 (repeatable)",
    )
    p.add_argument(
        "--init-from",
        required=stage == "finetune",
        default="",
        help="weights to start from: an mlflow run id (its checkpoint/last artifact) or a "
        "checkpoint folder or file",
    )
    p.add_argument("--data", default=None, help="data name for the experiment (default: source)")
    p.add_argument("--experiment", default=None, help="default: <stage>-<data>")
    p.add_argument("--run-name", default=None, help="default: experiment + config hash")
    p.add_argument(
        "--storage",
        default=str(DEFAULT_STORAGE),
        help="checkpoint storage (a shared folder on clusters)",
    )
    p.add_argument("--max-failures", type=at_least(0), default=2, help="worker restarts allowed")
    p.add_argument(
        "--mlflow-uri",
        default=None,
        help="tracking store (default: $MLFLOW_TRACKING_URI, else sqlite under data/mlflow/)",
    )
    p.add_argument("--no-mlflow", action="store_true", help="track nothing")
    p.add_argument(
        "--register-model",
        default=None,
        metavar="NAME",
        help="register the final depth and pose models in the mlflow Model Registry as "
        "NAME-depth and NAME-pose, tagged with the run, its data and what it started from",
    )
    p.add_argument(
        "--worker-logs", action="store_true", help="stream Ray worker logs to this terminal"
    )
    return p


def main(stage: str, description: str, argv: list[str] | None = None) -> int:
    """Parse, then run the job; a user error is one line and exit 2."""
    args = build_parser(stage, description).parse_args(argv)
    try:
        from pipeline.training_job import JobError, run_job  # torch and Ray load here

        try:
            return run_job(stage, args)
        except JobError as error:
            return cli.fail(stage, str(error))
    except KeyboardInterrupt:  # before training started (the job handles it after)
        print(f"\n{stage}: interrupted before training started", file=sys.stderr)
        return EXIT_INTERRUPTED
