"""Generate a synthetic driving dataset with exact ground truth in one of our input layouts.

Examples::

    python jobs/synth.py --layout kitti --out /tmp/synth_kitti
    python jobs/synth.py --layout sessions --out /tmp/fleet --sequences 8 --frames 300
    python jobs/synth.py --layout kitti --out /tmp/k --path kitti --kitti-sequences 00,05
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
import os

from ingest.synthetic import (
    KITTI_POSES_ENV,
    LAYOUTS,
    PATH_SOURCES,
    SynthConfig,
    default_kitti_poses_dir,
)
from ingest.synthetic.job import generate
from pipeline import cli

DEFAULTS = SynthConfig()


def build_parser() -> argparse.ArgumentParser:
    """The command line (defaults come from ``SynthConfig``)."""
    p = argparse.ArgumentParser(
        prog="synth", description=__doc__, formatter_class=cli.HelpFormatter
    )
    p.add_argument("--layout", required=True, choices=LAYOUTS, help="on-disk layout to write")
    p.add_argument("--out", required=True, type=Path, help="dataset root folder")
    p.add_argument(
        "--sequences",
        type=int,
        default=DEFAULTS.num_sequences,
        help="sequences (sessions), each its own world (default %(default)s)",
    )
    p.add_argument(
        "--frames",
        type=int,
        default=DEFAULTS.num_frames,
        help="frames per sequence at 10 Hz (default %(default)s)",
    )
    p.add_argument(
        "--size",
        default=f"{DEFAULTS.width}x{DEFAULTS.height}",
        help="image size WIDTHxHEIGHT, e.g. 1242x375 (default %(default)s)",
    )
    p.add_argument("--seed", type=int, default=DEFAULTS.seed, help="dataset seed (default 0)")
    p.add_argument(
        "--path",
        choices=PATH_SOURCES,
        default=DEFAULTS.path,
        help="camera paths: procedural stop-and-go drives (default, needs no data) "
        "or real KITTI ground-truth trajectories",
    )
    p.add_argument(
        "--kitti-sequences",
        default=",".join(DEFAULTS.kitti_sequences),
        help="KITTI sequences cycled over the output sequences (default 00..10)",
    )
    p.add_argument(
        "--kitti-start",
        type=int,
        default=DEFAULTS.kitti_start,
        help="first KITTI frame; the next round over the list continues after "
        "the previous sub-range (default 0)",
    )
    p.add_argument(
        "--kitti-poses",
        default=None,
        help=f"folder of KITTI poses/NN.txt (default ${KITTI_POSES_ENV} or "
        f"{default_kitti_poses_dir()})",
    )
    p.add_argument(
        "--stop-every",
        type=float,
        default=DEFAULTS.stop_every_s,
        help="procedural paths: mean seconds of driving between stops, 0 = never "
        "stop (default %(default)s)",
    )
    p.add_argument(
        "--stop-seconds",
        type=float,
        default=DEFAULTS.stop_duration_s,
        help="procedural paths: mean seconds standing at a stop (default %(default)s)",
    )
    p.add_argument(
        "--moving-objects",
        type=int,
        default=DEFAULTS.num_movers,
        help="moving cars per sequence (default %(default)s)",
    )
    p.add_argument("--static", action="store_true", help="fully static world (no moving cars)")
    p.add_argument(
        "--noise",
        type=float,
        default=DEFAULTS.noise_std,
        help="sensor noise, std in 8-bit levels (default %(default)s)",
    )
    p.add_argument(
        "--supersample",
        type=int,
        default=DEFAULTS.supersample,
        help="colour supersampling per axis; 1 relies on prefiltered textures "
        "(default %(default)s)",
    )
    p.add_argument("--split", default=DEFAULTS.split, help="cityscapes split (default train)")
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="processes, one sequence each (default: all cores)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, generate the dataset, report where it went."""
    parser = build_parser()
    return generate(parser.parse_args(argv), parser.error)


if __name__ == "__main__":
    raise SystemExit(main())
