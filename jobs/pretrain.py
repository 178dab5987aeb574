"""Self-supervised pre-training of the depth and two-stream pose nets on ingested shards.

    python jobs/pretrain.py --workers 2 [--shards DIR] [--preset cpu|paper] [--set k=v] ...
    ray job submit --working-dir . -- python jobs/pretrain.py --workers 8 --gpus-per-worker 1 \\
        --shards /shared/shards/d1m --storage /shared/runs

DDP over Ray Train workers (gloo on CPU, NCCL on GPU), an embedded local Ray unless
``RAY_ADDRESS`` names a cluster. One mlflow run in experiment ``pretrain-<data>`` (data from
the ingest source: d1m for fleet sessions, cityscapes, ...). The same command resumes from the
last checkpoint; a killed worker is restarted from it (``--max-failures``).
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

from pipeline.training_cli import main

if __name__ == "__main__":
    raise SystemExit(main("pretrain", __doc__))
