"""Demo: self-supervised depth and ego-motion on generated street sequences, one process.

    python jobs/demo.py [--steps 300] [--frames 60] [--size 128x128]

Renders synthetic sequences (camera paths from the real KITTI trajectories when
``../shared/data/kitti_odometry`` is present, procedural drives otherwise), trains the
``cpu`` preset's DispNet + two-stream pose net with the paper's objective on all but the
last sequence, and reports on the held-out one: the photometric loss and the depth error
against the renderer's exact depth, before and after training.

This is the part of the pipeline that exists today. Ingest into shards, Ray Train, mlflow
tracking and the KITTI-protocol evaluation are not run here because they are not built yet.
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
import logging
import time

import numpy as np
import torch

from ingest.synthetic import SynthConfig, default_kitti_poses_dir, make_sequence, parse_size
from ingest.synthetic import render_sequence as render_frames
from pipeline.batch import Batch
from pipeline.build import build_optimizer, build_sfm_model
from pipeline.config import load_config
from pipeline.in_memory import TripletSet, evaluate_heldout
from pipeline.runtime import tune_cpu_runtime
from pipeline.train_loop import train_step

log = logging.getLogger("demo")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=300, help="training steps")
    parser.add_argument("--frames", type=int, default=60, help="frames per sequence")
    parser.add_argument("--sequences", type=int, default=3, help="the last one is held out")
    parser.add_argument("--size", default="128x128", help="WxH of the rendered images")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override, e.g. loss.smoothness_weight=1e-3",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    tune_cpu_runtime()
    torch.manual_seed(args.seed)

    width, height = parse_size(args.size)
    kitti = default_kitti_poses_dir().is_dir()
    synth = SynthConfig(
        num_sequences=args.sequences,
        num_frames=args.frames,
        width=width,
        height=height,
        seed=args.seed,
        path="kitti" if kitti else "procedural",
        num_movers=1,
    )
    log.info(
        "rendering %d sequences x %d frames at %dx%d (%s camera paths)...",
        args.sequences,
        args.frames,
        width,
        height,
        "KITTI" if kitti else "procedural",
    )
    start = time.perf_counter()
    sets = []
    for index in range(args.sequences):
        sequence = make_sequence(synth, index)
        frames = list(render_frames(sequence))
        sets.append(
            TripletSet.from_sequence(
                np.stack([f.rgb for f in frames]),
                np.stack([f.depth for f in frames]),
                sequence.camera.K,
            )
        )
    log.info("  done in %.1f s", time.perf_counter() - start)
    train, heldout = TripletSet.concat(sets[:-1]), sets[-1]

    cfg = load_config(
        "cpu", overrides=[f"data.height={height}", f"data.width={width}", *args.overrides]
    )
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    before = evaluate_heldout(model, heldout)
    log.info(
        "held-out before training: photometric %.4f, depth abs rel %.3f",
        before["photometric"],
        before["abs_rel"],
    )

    generator = torch.Generator().manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    start = time.perf_counter()
    for step in range(1, args.steps + 1):
        batch: Batch = train.sample(cfg.optim.batch_size, rng)
        terms = train_step(model, optimizer, batch, generator=generator)
        if step % 25 == 0 or step == 1:
            log.info(
                "step %4d/%d  loss %.4f  photometric %.4f  smoothness %.4f  (%.1f s)",
                step,
                args.steps,
                terms["loss"],
                terms["photometric"],
                terms["smoothness"],
                time.perf_counter() - start,
            )
    after = evaluate_heldout(model, heldout)
    log.info(
        "held-out after %d steps:  photometric %.4f, depth abs rel %.3f "
        "(constant-depth baseline %.3f)",
        args.steps,
        after["photometric"],
        after["abs_rel"],
        after["abs_rel_constant"],
    )
    verdict = "beats" if after["abs_rel"] < after["abs_rel_constant"] else "does NOT beat"
    log.info("learned depth %s the constant-depth baseline on the held-out sequence", verdict)
    log.info("not run (not built yet): shards ingest, Ray Train DDP, mlflow, KITTI evaluation")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
