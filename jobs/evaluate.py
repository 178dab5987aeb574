"""Evaluate a trajectory against ground truth: KITTI devkit drift, snippet ATE, ATE, RPE.

Examples::

    python jobs/evaluate.py --gt poses/09.txt --est 09.txt
    python jobs/evaluate.py --gt poses/09.txt --est 09.txt --align snippet5 --json 09.json
    python jobs/evaluate.py --gt poses/00.txt --times times.txt --est 00_tum.txt --plot 00.png

Or evaluate a trained model (an mlflow run id or a checkpoint folder) on sequences with
ground truth, laid out like the paper's Tables 2 and 3::

    python jobs/evaluate.py --run <run id> --kitti-odometry DIR --sequences 09 10

It runs the pose net pairwise over each sequence (batched, at the model's input size), chains
the predictions, computes every metric below (and depth metrics where the sequence has GT
depth), writes KITTI and TUM trajectories, metrics JSON and plots to ``--out``, and logs them
as a linked run in mlflow experiment ``evaluate`` (``--no-mlflow`` to skip).

Trajectory files work on any pair, like the devkit or evo: KITTI 12-column, 13-column (index + 12,
frames may be missing) or TUM files, detected from the column count unless given. A TUM file is
matched to a KITTI file by timestamps, so the KITTI side then needs ``--times``.

The job is three steps: get (GT, estimate, matched frames) poses (``poses_from_files``),
``pipeline.metrics.evaluate_odometry``, then ``write_outputs``. Evaluating a model adds only
another first step: chain its ``T_{i+1}_i`` predictions with
``pipeline.trajectory.chain_relative_transforms``.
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
from pipeline.metrics import ALIGN_DESCRIPTIONS, ALIGN_MODES, SNIPPET_PROTOCOLS
from pipeline.trajectory import DEFAULT_MAX_TIME_DIFF_S, FORMATS
from pipeline.trajectory_evaluation import evaluate_files


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="evaluate", description=__doc__, formatter_class=cli.HelpFormatter
    )
    formats = ["auto", *FORMATS]
    p.add_argument("--gt", type=Path, help="ground-truth trajectory file")
    p.add_argument("--est", type=Path, help="estimated trajectory file")
    model = p.add_argument_group("evaluating a model (instead of --gt/--est)")
    model.add_argument("--run", help="mlflow run id of a training job, or a checkpoint folder")
    model.add_argument("--kitti-odometry", type=Path, help="KITTI odometry root (sequences/NN)")
    model.add_argument("--source", default=None, help="another ingest source layout with GT poses")
    model.add_argument("--input", type=Path, default=None, help="its root folder")
    model.add_argument("--sequences", nargs="*", default=[], help="names (default: all)")
    model.add_argument("--batch", type=int, default=16, help="frames per network pass")
    model.add_argument(
        "--depth-crop",
        choices=("garg", "none"),
        default="garg",
        help="crop for depth metrics: garg (KITTI LiDAR convention) or none (full frame)",
    )
    model.add_argument(
        "--mirror-average",
        action="store_true",
        help="average each motion with the mirrored frame pair's (a second pose-net pass)",
    )
    model.add_argument(
        "--static-pairs",
        action="store_true",
        help="also pair each frame with itself and report the static share: the motion the "
        "pose net predicts then over the motion it predicts for the true pair (near 1: it reads "
        "the motion off single images; a second pose-net pass)",
    )
    model.add_argument(
        "--stride-pairs",
        action="store_true",
        help="also predict the motion of frames two apart and report the stride-2 step ratio: "
        "that step over the one-frame step (about 2 for a net that measures the motion, 1 for "
        "one that reads it off the first image; the truth beside it; another pose-net pass)",
    )
    model.add_argument(
        "--trained-weights",
        action="store_true",
        help="evaluate the trained weights of a checkpoint that also has their moving average "
        "(optim.weight_average_decay; by default the average is evaluated)",
    )
    model.add_argument("--out", type=Path, default=None, help="output folder (default data/eval)")
    model.add_argument("--mlflow-uri", default=None, help="default: $MLFLOW_TRACKING_URI/local")
    model.add_argument("--no-mlflow", action="store_true", help="log no evaluation run")
    p.add_argument(
        "--align",
        choices=ALIGN_MODES,
        default="none",
        help="alignment before t_rel/r_rel, ATE and RPE (default none, as the "
        "devkit): " + "; ".join(f"{k}: {v}" for k, v in ALIGN_DESCRIPTIONS.items()),
    )
    p.add_argument(
        "--format",
        choices=formats,
        default="auto",
        help="format of --est (default: from the column count, 12/13/8)",
    )
    p.add_argument("--gt-format", choices=formats, default="auto", help="format of --gt")
    p.add_argument(
        "--times",
        type=Path,
        default=None,
        help="timestamps (one per line, KITTI times.txt) of whichever file is KITTI, "
        "to match it to a TUM file",
    )
    p.add_argument(
        "--max-diff",
        type=float,
        default=DEFAULT_MAX_TIME_DIFF_S,
        help="max timestamp difference for a match, s (default %(default)s)",
    )
    p.add_argument(
        "--snippet-protocol",
        choices=SNIPPET_PROTOCOLS,
        default="sfmlearner",
        help="snippet ATE: full centred snippets (sfmlearner, default, parity with "
        "the published numbers) or monodepth2's, with the short trailing ones",
    )
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON here")
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        help="write a PNG: top-down trajectory and per-length drift bars",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.run is not None:
        from pipeline.model_evaluation import evaluate_run  # torch only when a model is evaluated

        return evaluate_run(args, parser)
    return evaluate_files(args, parser)


if __name__ == "__main__":
    raise SystemExit(main())
