"""Ingest driving footage into webdataset shards, a Parquet manifest and a JSON summary.

    python jobs/ingest.py --source sessions --input DIR --out DIR [--dedup thumbnail] ...
    ray job submit --working-dir . -- python jobs/ingest.py --source ... --out /abs/path

One Ray task per session, or per chunk of ``--chunk-frames`` frames of a longer one (retried on
worker failure). ``OUT/_ingest.json`` records what the output is made of (input, source, every
option, a fingerprint of each session's files): rerunning the same command after a kill resumes
(a unit whose record exists in ``OUT/_sessions/`` is skipped) and ends with the same bytes; any
other input or option is refused with what differs (a new ``--out``, or ``--overwrite``).
Without ``RAY_ADDRESS`` an embedded local Ray starts. Every input frame has a row in the
manifest (kept, redundant, or rejected with a reason and a detail); ``--strict`` exits 3 when
any frame was rejected.

The finished ingest is logged as an mlflow run (params, counts and keep ratios, the dataset
digest, summary and manifest as artifacts) in experiment ``--experiment`` of ``--mlflow-uri``
(default ``$MLFLOW_TRACKING_URI``, else a sqlite store under ``data/mlflow/``); ``--no-mlflow``
skips it.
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

from pipeline import ingest_job


def main(argv: list[str] | None = None) -> int:
    return ingest_job.main(__doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
