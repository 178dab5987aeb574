"""The whole pipeline end to end on generated data, the way a user runs it (``make demo``).

    python jobs/demo.py [--scale 1] [--keep-ray] [--quick] [--data DIR]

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
on failure or Ctrl-C). Data goes to ``data/demo/`` (``--data``), runs to the default mlflow
store ``data/mlflow/`` (or ``$MLFLOW_TRACKING_URI``). ``--scale N`` multiplies frames and
steps (default 1: about 8 minutes on 2 cores); ``--quick`` is the same pipeline at a plumbing
size (tests use it). The demo shows the machinery; a model that beats the baselines needs
the budget of ``jobs/benchmark.py learning``.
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

from pipeline import cli
from pipeline.demo_job import DEMO_DATA, run_demo


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="demo", description=__doc__, formatter_class=cli.HelpFormatter)
    p.add_argument("--scale", type=int, default=1, help="multiplies frames and steps")
    p.add_argument("--keep-ray", action="store_true", help="leave the Ray head running")
    p.add_argument("--quick", action="store_true", help="plumbing size (about 3 minutes)")
    p.add_argument("--data", type=Path, default=DEMO_DATA, help="where the demo's data go")
    p.add_argument("--ray-port", type=int, default=6379, help="GCS port of the local head")
    p.add_argument("--dashboard-port", type=int, default=8265, help="Ray dashboard port")
    p.add_argument("--agent-port", type=int, default=52365, help="Ray dashboard agent port")
    return run_demo(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
