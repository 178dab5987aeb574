"""Run a trained model over a new drive: trajectory, depth maps, previews and a summary.

Examples::

    python jobs/infer.py --run runs/pretrain/checkpoint --images drive/images --out out/drive
    python jobs/infer.py --run 0f3c9a...e1 --images drive.mp4 --intrinsics cam.json --out out/
    python jobs/infer.py --run ckpt/ --images kitti/sequences/09/image_2 --out out/09 --batch 32

``--run`` is a checkpoint folder (or its ``checkpoint.pt``) or an mlflow run id, whose
``checkpoint/last`` artifact is downloaded into a temporary folder (removed afterwards) from
``--mlflow-uri``, else ``$MLFLOW_TRACKING_URI``, else the embedded store. The network is rebuilt
from the config stored in the checkpoint (``pipeline.inference``).

``--images`` is a folder of ``*.png`` / ``*.jpg`` / ``*.jpeg`` frames (in name order; names
that are integers in numeric order) or a video file OpenCV can open. Frames are streamed: each
is decoded, resized to the network size (``INTER_AREA`` when shrinking, exactly as
``pipeline.dataset.decode_rgb`` does for training) and dropped after its network pass.

Intrinsics are required, so that the outputs can be used metrically later (evaluation,
fine-tuning, reprojection); the pose net itself does not take K. Without ``--intrinsics``
they are looked up beside the footage: for a folder, ``intrinsics.json`` (the ``sessions``
layout: ``fx, fy, cx, cy`` or a 3x3 ``K``, optional ``width, height``) or a KITTI ``calib.txt``
(the ``P2`` line), in the folder or its parent; for a video, ``<video stem>.json`` or
``intrinsics.json`` beside it. ``--intrinsics FILE`` takes either format, or a text file of the
9 numbers of K. K describes the input images; one stated for another image size of the same
aspect ratio is rescaled to the input size (half-pixel rule of ``models.geometry``).

Outputs in ``--out``:

- ``trajectory_kitti.txt``: KITTI 12 columns, camera-to-world poses, frame 0 the identity.
- ``trajectory_tum.txt``: ``timestamp tx ty tz qx qy qz qw``; timestamps from a KITTI
  ``times.txt`` in or beside the folder, else frame index / ``--fps`` (default: the video's own
  frame rate, else 10 Hz, KITTI's).
- ``depth/NNNNNN.png``: 16-bit KITTI depth PNGs (value / 256 = depth, 0 = none, capped at
  255.99) at the **network size** ``cfg.data.width x cfg.data.height``, where the depth net
  predicts; depth is in the model's network units.
- ``depth_color/NNNNNN.jpg``: inverse-depth previews, each normalised to its own 5th..95th
  percentile (``pipeline.validation.colorize``), so colours do not compare across frames.
- ``trajectory.png``: top-down x-z plot; ``intrinsics.json``: the K used, at the input size;
  ``summary.json``: frame count, inference frames/s, source, checkpoint / run, config preset.

Monocular scale is arbitrary: translations and depths are in the model's network units, not
metres, and are only consistent with each other (align with ``jobs/evaluate.py --align``).

A bad input (no frames, an unreadable or truncated image, frames of differing sizes, a video
OpenCV cannot open, fewer than 2 frames, missing intrinsics) stops the job with a message
naming the path and exit status 2; the frame checks that need decoding happen while the
frames stream, so the outputs of the frames before it may already be written.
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

from ingest.footage import DEFAULT_FPS
from pipeline import cli

# pipeline.inference.DEFAULT_BATCH, written out here so that --help needs no torch (a test
# pins the two together).
BATCH_DEFAULT = 16

EXIT_BAD_INPUT = 2  # argparse's status for a bad command line; a bad input file is the same


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="infer", description=__doc__, formatter_class=cli.HelpFormatter
    )
    p.add_argument("--run", required=True, help="mlflow run id, or a checkpoint folder / file")
    p.add_argument(
        "--images", required=True, type=Path, help="folder of PNG/JPEG frames, or a video file"
    )
    p.add_argument(
        "--intrinsics",
        type=Path,
        default=None,
        help="intrinsics.json, KITTI calib.txt (P2) or 9 numbers of K (default: beside --images)",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    p.add_argument(
        "--batch",
        type=cli.at_least(1),
        default=BATCH_DEFAULT,
        help="frames per network pass",
    )
    p.add_argument("--mlflow-uri", default=None, help="tracking store of a --run id")
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="frame rate for the TUM timestamps when there is no times.txt "
        f"(default: the video's own, else {DEFAULT_FPS:g})",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.fps is not None and not args.fps > 0:
        parser.error(f"--fps must be > 0, got {args.fps}")
    from pipeline.infer_job import run_inference  # torch and mlflow load here

    try:
        summary = run_inference(args)
    except (OSError, ValueError) as error:  # InputError, checkpoint, trajectory and store errors
        print(f"infer: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(
        f"{summary['frames']} frames at {summary['inference_fps']:.1f} frames/s; "
        f"outputs in {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
