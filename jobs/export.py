"""Export a trained model's depth and pose networks as ``torch.export`` programs.

    python jobs/export.py --run <mlflow run id | checkpoint folder> --out DIR [--check]

Writes ``DIR/depth.pt2`` (image (B, 3, H, W) in [0, 1] -> depth (B, 1, H, W)) and
``DIR/pose.pt2`` ((rgb_first, rgb_second) -> ``T_second_first`` (B, 4, 4)) at the model's
training size, with a dynamic batch (``pipeline/export.py``), plus ``DIR/export.json`` (input
size, source, config). ``--check`` reloads both programs and compares them with the eager model
on random images (max abs difference printed; non-zero exit above the tolerance). Load them
with ``torch.export.load(path).module()``; no project code is needed to run them.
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="export", description=__doc__, formatter_class=cli.HelpFormatter
    )
    p.add_argument("--run", required=True, help="mlflow run id or checkpoint folder")
    p.add_argument(
        "--out", required=True, type=Path, help="folder for depth.pt2, pose.pt2, export.json"
    )
    p.add_argument("--check", action="store_true", help="compare the programs with eager")
    p.add_argument("--mlflow-uri", default=None, help="for a run id (default: env / local)")
    args = p.parse_args(argv)
    from pipeline.export_job import export_run  # torch and mlflow load here

    return export_run(args)


if __name__ == "__main__":
    raise SystemExit(main())
