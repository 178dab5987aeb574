"""Fine-tune a pre-trained model (e.g. on KITTI shards): new optimiser and schedule, same loop.

    python jobs/finetune.py --workers 2 --shards DIR --init-from <mlflow run id | checkpoint>

``--init-from`` loads only the networks' weights: from an mlflow run id (its
``checkpoint/last`` artifact, downloaded) or a checkpoint folder. The run lands in experiment
``finetune-<data>`` (e.g. ``finetune-kitti``) tagged with the run it started from, and that run
is tagged back (``finetuned_by``), so the dashboard shows pre-train -> fine-tune.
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
    raise SystemExit(main("finetune", __doc__))
