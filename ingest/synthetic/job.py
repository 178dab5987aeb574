"""The generator behind ``jobs/synth.py``: parsed arguments to a ``SynthConfig``, the dataset
written, and where each sequence went.

The command line itself stays in the job (its help formatter is ``pipeline.cli``'s, which
``ingest`` does not import); this module reads only the attributes of its parsed arguments.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import NoReturn

from ingest.images import parse_size
from ingest.synthetic.dataset import write_dataset
from ingest.synthetic.progress import ProgressLine
from ingest.synthetic.sequence import SynthConfig


def config_from_args(args: argparse.Namespace) -> SynthConfig:
    """Translate parsed arguments into a ``SynthConfig`` (raises ``ValueError`` on bad input)."""
    width, height = parse_size(args.size)
    return SynthConfig(
        num_sequences=args.sequences,
        num_frames=args.frames,
        width=width,
        height=height,
        seed=args.seed,
        path=args.path,
        kitti_sequences=tuple(s.strip() for s in args.kitti_sequences.split(",") if s.strip()),
        kitti_start=args.kitti_start,
        kitti_poses_dir=args.kitti_poses,
        stop_every_s=args.stop_every,
        stop_duration_s=args.stop_seconds,
        num_movers=0 if args.static else args.moving_objects,
        noise_std=args.noise,
        supersample=args.supersample,
        split=args.split,
    )


def generate(args: argparse.Namespace, error: Callable[[str], NoReturn]) -> int:
    """Generate the dataset, report where it went; return the exit status.

    A bad input (``ValueError``, ``FileNotFoundError``) goes to ``error``, the parser's own
    ``parser.error``: usage, the message, exit 2.
    """
    try:
        config = config_from_args(args)
        progress = None if args.quiet else ProgressLine(f"synth {args.layout}", sys.stderr)
        infos = write_dataset(
            config, args.layout, args.out, workers=args.workers, progress=progress
        )
    except (ValueError, FileNotFoundError) as bad_input:
        error(str(bad_input))
    if not args.quiet:
        for info in infos:
            sys.stderr.write(f"  {info.folder}: {info.num_frames} frames ({info.source})\n")
    return 0
