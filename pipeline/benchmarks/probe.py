"""A cheap learning probe: the project's model and training step, one process, in-memory worlds.

    python jobs/benchmark.py probe --name NAME --steps 1500 [--set KEY=VALUE ...]
        [--config FILE.toml] [--stride 1|mix|mostly-2|1-3|1-4] [--snippet 3|5] [--seed 1]
        [--train-worlds 48] [--eval-every 500] [--threads N] [--loss-scan]
        [--continue-from CHECKPOINT] [--save-checkpoint DIR]

For questions that a full learning-benchmark run (Ray, shards, 30+ minutes) answers too slowly:
does a setting make the pose net compare its two frames, and how soon? It trains the ``cpu``
preset with ``--set`` overrides by ``pipeline.train_loop.train_step`` (with the preset's
schedule, warm-up and weight average) on the learning benchmark's training worlds (rendered
once, JPEG round-tripped as ingest stores them, cached under ``data/probe/``), and scores the
weight average every ``--eval-every`` steps on held-out **validation** worlds along KITTI paths
that neither the training nor the benchmark's test worlds use, with the evaluation code of
``jobs/evaluate.py --run``: static share, stride-2 ratio, yaw gain and correlation, snippet
ATE and drift against the constant straight-ahead step, depth abs rel. Test worlds are never
touched here. The validation worlds are those of the learning benchmark
(``learning_worlds``: paths 03, 04, 07), rendered in memory the same way.

The worlds are rendered at the network input, ``data.width`` x ``data.height``, with KITTI's
horizontal field of view: ``--set data.width=256 --set data.height=64`` probes an input as wide
as KITTI's (twice the pixels per degree) at the pixel count of the ``cpu`` preset's 128x128.

``--stride mix`` draws, per sample, a context stride k of 1 or 2 frames ((t-k, t, t+k)), so
that the first image of a pose pair no longer fixes the step (what the shards give is k = 1);
``mostly-2`` draws k = 2 for three samples in four; ``1-3`` and ``1-4`` draw k uniformly up to 3
or 4 (a wider spread of steps to measure).

``--continue-from CHECKPOINT`` goes on from a run's checkpoint (its trained weights, Adam's
moments and its weight average) at the rates of this invocation's config, and scores the
checkpoint first: what would a lower rate late in the run, or another setting, change.
``--save-checkpoint DIR`` writes the probe's last state there as a training checkpoint, for
``jobs/evaluate.py`` or ``jobs/benchmark.py tower-response``.

The result (config, every evaluation, wall time) is written to ``data/probe/NAME.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ingest.synthetic import make_sequence, render_sequence
from pipeline import cli
from pipeline.averaging import WeightAverage
from pipeline.benchmarks.learning_worlds import (
    SIZE,
    TRAIN_FRAMES,
    TRAIN_PATHS,
    TRAIN_SEED,
    VAL_FRAMES,
    VAL_PATHS,
    VAL_SEED,
    world_config,
)
from pipeline.benchmarks.world_truth import depth_scale, true_context_motions
from pipeline.build import build_optimizer, build_scheduler, build_sfm_model
from pipeline.checkpoint import (
    TrainState,
    load_checkpoint,
    load_weights,
    restore_average,
    save_checkpoint,
)
from pipeline.config import load_config, to_flat_dict
from pipeline.evaluation import EvalFrame, evaluate_sequence, score_trajectory
from pipeline.metrics import STRAIGHT_AHEAD_STEP
from pipeline.runtime import tune_cpu_runtime
from pipeline.train_loop import train_step

REPO = Path(__file__).resolve().parents[2]
OUT = REPO / "data" / "probe"
JPEG_QUALITY = 95
# Context strides a sample's k is drawn from, uniformly: "mostly-2" puts three in four samples
# at k = 2 (more of the loss on the longer step, the stride-2 ratio's pressure); "1-3" and "1-4"
# widen the spread of the steps the pose net must tell apart.
STRIDES = {"1": (1,), "mix": (1, 2), "mostly-2": (1, 2, 2, 2), "1-3": (1, 2, 3),
           "1-4": (1, 2, 3, 4)}  # fmt: skip
# Context offsets of a sample: the shards' (t-1, t, t+1), or SfMLearner's 5-frame snippet.
SNIPPETS = {3: (-1, 1), 5: (-2, -1, 1, 2)}


@dataclass(frozen=True)
class World:
    frames: np.ndarray  # (F, H, W, 3) uint8, JPEG round-tripped
    jpegs: list[bytes]
    depth: np.ndarray  # (F, H, W) float32 metres, 0 = none
    poses: np.ndarray  # (F, 4, 4) T_world_cam
    K: np.ndarray  # (3, 3)


def frame_tensor(frames: np.ndarray) -> torch.Tensor:
    """(..., H, W, 3) uint8 frames -> (..., 3, H, W) float in [0, 1]."""
    return torch.from_numpy(frames).movedim(-1, -3).float() / 255.0


def render_worlds(paths: tuple[str, ...], seed: int, count: int, frames: int,
                  width: int = SIZE, height: int = SIZE) -> list[World]:  # fmt: skip
    """``count`` worlds along KITTI ``paths`` (cycled) at ``width`` x ``height``, cached as
    one npz per set."""
    size = f"{width}" if width == height else f"{width}x{height}"  # square: the old names
    cache = OUT / f"worlds-{'-'.join(paths)}-s{seed}-n{count}-f{frames}-{size}.npz"
    config = world_config(paths, seed, count, frames, width=width, height=height)
    if cache.is_file():
        data = np.load(cache)
        return [_world(_jpegs(data, i), data[f"depth{i}"], data[f"poses{i}"], data["K"])
                for i in range(count)]  # fmt: skip
    arrays: dict[str, np.ndarray] = {}
    for i in range(count):
        sequence = make_sequence(config, i)
        rendered = list(render_sequence(sequence))
        encoded = [_encode(frame.rgb) for frame in rendered]
        arrays[f"jpeg_ends{i}"] = np.cumsum([len(b) for b in encoded])
        arrays[f"jpeg{i}"] = np.frombuffer(b"".join(encoded), np.uint8)
        arrays[f"depth{i}"] = np.stack([frame.depth for frame in rendered]).astype(np.float32)
        arrays[f"poses{i}"] = sequence.path.poses
        arrays["K"] = sequence.camera.K
        print(f"  rendered world {i + 1}/{count}", file=sys.stderr, flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    np.savez(cache, **arrays)
    return render_worlds(paths, seed, count, frames, width, height)


def probe_worlds(train_worlds: int, width: int = SIZE, height: int = SIZE
                 ) -> tuple[list[World], list[World]]:  # fmt: skip
    """The learning benchmark's first ``train_worlds`` training worlds and its validation
    worlds (``learning_worlds``) at ``width`` x ``height`` (the network input, so that a
    probe of another input shape sees the same field of view with other pixels), rendered
    once and cached; never its test worlds."""
    train = render_worlds(TRAIN_PATHS, TRAIN_SEED, train_worlds, TRAIN_FRAMES, width, height)
    return train, render_worlds(VAL_PATHS, VAL_SEED, len(VAL_PATHS), VAL_FRAMES, width, height)


def _encode(rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])  # fmt: skip
    assert ok
    return data.tobytes()


def _jpegs(data: Mapping[str, np.ndarray], i: int) -> list[bytes]:
    """World i's JPEG files from a cache: its bytes (uint8) and where each file ends; caches
    written before kept both in one int64 array, the ends first (one per frame)."""
    if f"jpeg_ends{i}" in data:
        ends, payload = data[f"jpeg_ends{i}"], data[f"jpeg{i}"].tobytes()
    else:
        packed = data[f"jpeg{i}"]
        count = len(data[f"poses{i}"])
        ends, payload = packed[:count], packed[count:].astype(np.uint8).tobytes()
    starts = np.concatenate([[0], ends[:-1]])
    return [payload[a:b] for a, b in zip(starts, ends, strict=True)]


def _world(jpegs: list[bytes], depth: np.ndarray, poses: np.ndarray, K: np.ndarray) -> World:
    frames = np.stack([cv2.cvtColor(cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR),
                                    cv2.COLOR_BGR2RGB) for j in jpegs])  # fmt: skip
    return World(frames, jpegs, depth, poses, K.astype(np.float32))


def draw_batch(worlds: list[World], batch: int, strides: tuple[int, ...],
               rng: np.random.Generator, offsets: tuple[int, ...] = (-1, 1),
               ) -> dict[str, torch.Tensor]:  # fmt: skip
    """Samples of a target and its contexts at ``offsets`` times a stride k (drawn per
    sample from ``strides``), in a world drawn per sample."""
    tgt, ctx, Ks = [], [], []
    reach = max(abs(o) for o in offsets)
    for _ in range(batch):
        world = worlds[rng.integers(len(worlds))]
        k = int(rng.choice(strides))
        t = int(rng.integers(k * reach, len(world.frames) - k * reach))
        tgt.append(world.frames[t])
        ctx.append(np.stack([world.frames[t + k * o] for o in offsets]))
        Ks.append(world.K)

    return {"rgb_tgt": frame_tensor(np.stack(tgt)), "rgb_ctx": frame_tensor(np.stack(ctx)),
            "K": torch.from_numpy(np.stack(Ks))}  # fmt: skip


def evaluate(model, cfg, worlds: list[World]) -> dict[str, float]:
    """Pooled validation metrics and the straight-ahead ratios (frame-weighted means)."""
    model.eval()
    per_world = []
    for i, world in enumerate(worlds):
        frames = [EvalFrame(j, p, k / 10.0, d) for k, (j, p, d) in
                  enumerate(zip(world.jpegs, world.poses, world.depth, strict=True))]  # fmt: skip
        with torch.no_grad():
            result = evaluate_sequence(
                model,
                cfg,
                f"val{i}",
                frames,
                batch_size=16,
                depth_crop="none",
                static_pairs=True,
                stride_pairs=True,
            )
        metrics = result.metrics()
        motions = np.repeat(STRAIGHT_AHEAD_STEP[None], len(world.poses) - 1, axis=0)
        straight = score_trajectory(f"val{i}", world.poses, motions).metrics()
        for key in ("ate5_mean", "ate3_mean", "t_rel_snippet", "r_rel_snippet"):
            metrics[f"{key}_vs_straight"] = metrics[key] / straight[key]
        per_world.append(metrics)
    pooled = {}
    weights = np.array([m["frames"] for m in per_world])
    for key in per_world[0]:
        values = np.array([m.get(key, math.nan) for m in per_world])
        ok = ~np.isnan(values)
        pooled[key] = float(np.average(values[ok], weights=weights[ok])) if ok.any() else math.nan
    pooled["worlds"] = per_world
    return pooled


SCAN_SCALES = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.4, 2.0)
SCAN_EVERY = 5  # validation targets: every 5th frame
SCAN_VARIANTS = {"as trained": (True, True), "no auto-mask": (False, True),
                 "no minimum": (True, False), "neither": (False, False)}  # fmt: skip


def loss_scan(model, worlds: list[World], stride: int = 1) -> dict[str, list[float]]:
    """The photometric loss of the model's own depth with the true motions to the contexts
    ``stride`` frames either side, their translation scaled by each of ``SCAN_SCALES`` around
    the truth (in the model's depth units: the true step times median(predicted) /
    median(true depth)), under the objective as trained and with the auto-mask or the
    per-pixel minimum turned off. How sharply the loss rises away from 1 is how strongly
    self-supervision asks for the right step; where it is lowest at stride 2 against stride 1
    is the stride-2 ratio that the objective asks for with this depth."""
    model.eval()
    totals = {name: np.zeros(len(SCAN_SCALES)) for name in SCAN_VARIANTS}
    count = 0
    for world in worlds:
        frames = frame_tensor(world.frames)
        for t in range(stride, len(frames) - stride, SCAN_EVERY):
            tgt = frames[t : t + 1]
            ctx = torch.stack([frames[t - stride], frames[t + stride]])[None]
            K = torch.from_numpy(world.K)[None]
            with torch.no_grad():
                disps = model.depth_net(tgt)
                ratio = depth_scale(model.depth_from_disp(disps[0])[0, 0], world, t)
                truth = true_context_motions(world, t, stride).float()
                for j, scale in enumerate(SCAN_SCALES):
                    T = truth.clone()
                    T[:, :3, 3] *= ratio * scale
                    for name, (automask, minimum) in SCAN_VARIANTS.items():
                        model.objective_spec = model.objective_spec._replace(
                            automask=automask, min_over_sources=minimum
                        )
                        loss, _, _ = model.objective(tgt, ctx, K, disps, T[None])
                        totals[name][j] += float(loss.photometric)
            count += 1
    model.objective_spec = model.objective_spec._replace(automask=True, min_over_sources=True)
    return {name: (values / count).tolist() for name, values in totals.items()}


SHOWN = (("static_t_share", "static"), ("stride2_step_ratio", "stride2"), ("yaw_gain", "yaw gain"),
         ("yaw_corr", "yaw corr"), ("ate5_mean_vs_straight", "ATE5/str"),
         ("t_rel_snippet_vs_straight", "t_rel/str"), ("depth_abs_rel", "abs rel"))  # fmt: skip


def probe_parser(prog: str, description: str | None, *, steps: int, threads: int
                 ) -> argparse.ArgumentParser:  # fmt: skip
    """The arguments every probe takes (``--name``, ``--steps``, ``--eval-every``, ``--seed``,
    ``--train-worlds``, ``--set``, ``--config``, ``--threads``)."""
    p = argparse.ArgumentParser(prog=prog, description=description,
                                formatter_class=cli.HelpFormatter)  # fmt: skip
    p.add_argument("--name", required=True)
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--eval-every", type=int, default=500)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--train-worlds", type=int, default=48)
    p.add_argument("--set", dest="overrides", action="append", default=[], help="KEY=VALUE")
    p.add_argument("--config", dest="configs", action="append", default=[],
                   help="TOML files over the cpu preset (infra/experiments)")  # fmt: skip
    p.add_argument("--threads", type=int, default=threads, help="torch threads (0: torch's)")
    return p


def strides_arg(text: str) -> tuple[int, ...]:
    """Frame strides from the command line: ``"0,1,2"`` -> (0, 1, 2), each >= 0."""
    try:
        strides = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"strides must be integers like 0,1,2: {text!r}") from None
    if not strides or min(strides) < 0:
        raise argparse.ArgumentTypeError(f"strides must be >= 0: {text!r}")
    return strides


def record_evaluation(record: dict, metrics: dict[str, float], *, step: int, started: float,
                      losses: list[float], shown: tuple[tuple[str, str], ...]) -> None:  # fmt: skip
    """Add an evaluation at ``step`` to ``record``, print its ``shown`` metrics and write the
    record to ``data/probe/NAME.json``."""
    metrics |= {"step": step, "minutes": (time.monotonic() - started) / 60,
                "train_loss": float(np.mean(losses[-100:]))}  # fmt: skip
    record["evaluations"].append(metrics)
    text = "  ".join(f"{label} {metrics.get(key, math.nan):.2f}" for key, label in shown)
    print(f"{record['name']} step {step} ({metrics['minutes']:.1f} min, loss "
          f"{metrics['train_loss']:.3f}): {text}", flush=True)  # fmt: skip
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{record['name']}.json").write_text(json.dumps(record, indent=1, default=float))


def save_probe_state(directory: str, model, optimizer: torch.optim.Optimizer, scheduler,
                     average: WeightAverage, cfg, *, steps: int) -> None:  # fmt: skip
    """Write a probe's last state as a training checkpoint (``--save-checkpoint``): readers
    (``load_model``, ``tower-response``) get the weight average the probe scored, and
    ``--continue-from`` takes up the weights, Adam's moments and the average."""
    state = TrainState(step=steps, samples_seen=steps * cfg.optim.batch_size)
    save_checkpoint(directory, model=model, optimizer=optimizer, scheduler=scheduler,
                    state=state, cfg=cfg, average=average)  # fmt: skip


def continue_from(path: str, model, optimizer: torch.optim.Optimizer, average: WeightAverage
                  ) -> None:  # fmt: skip
    """Take up a run where its checkpoint left it: the trained weights, Adam's moments and the
    weight average, but the learning rates of ``optimizer`` as built (so that a probe can ask
    what a lower rate late in a run would do, against going on at the same rate). Build the
    scheduler after this call: it takes its base rates from the groups."""
    checkpoint = load_checkpoint(path)
    load_weights(model, checkpoint, averaged=False)
    rates = [group["lr"] for group in optimizer.param_groups]
    optimizer.load_state_dict(checkpoint["optimizer"])
    for group, rate in zip(optimizer.param_groups, rates, strict=True):
        group["lr"] = group["initial_lr"] = rate
    restore_average(checkpoint, average)


def main(argv: list[str] | None = None) -> int:
    p = probe_parser("benchmark probe", __doc__, steps=1500, threads=0)
    p.add_argument("--stride", choices=sorted(STRIDES), default="1")
    p.add_argument("--snippet", type=int, choices=sorted(SNIPPETS), default=3)
    p.add_argument("--loss-scan", action="store_true",
                   help="at the end: loss vs step scale, contexts 1 and 2 frames away")  # fmt: skip
    p.add_argument("--continue-from", metavar="CHECKPOINT", default="",
                   help="go on from a run's checkpoint (weights, Adam moments, weight average) "
                        "at this invocation's learning rates")  # fmt: skip
    p.add_argument("--save-checkpoint", metavar="DIR", default="",
                   help="write the last state there as a training checkpoint")  # fmt: skip
    args = p.parse_args(argv)
    tune_cpu_runtime()
    if args.threads:
        torch.set_num_threads(args.threads)
    offsets = SNIPPETS[args.snippet]
    context = f"data.context_offsets={list(offsets)}"
    cfg = load_config(
        "cpu", paths=args.configs, overrides=[f"seed={args.seed}", context, *args.overrides]
    )
    train, val = probe_worlds(args.train_worlds, cfg.data.width, cfg.data.height)
    torch.manual_seed(cfg.seed)
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    average = WeightAverage(model, cfg.optim.weight_average_decay)
    if args.continue_from:
        continue_from(args.continue_from, model, optimizer, average)
    samples = sum(len(w.frames) - 2 for w in train)
    scheduler = build_scheduler(cfg, optimizer, max(samples // cfg.optim.batch_size, 1))
    generator = torch.Generator().manual_seed(cfg.seed * 7919)
    rng = np.random.default_rng(cfg.seed)
    strides = STRIDES[args.stride]
    record = {"name": args.name, "argv": argv or sys.argv[1:], "config": to_flat_dict(cfg),
              "evaluations": []}  # fmt: skip
    started, losses = time.monotonic(), []
    if args.continue_from:  # where it starts from, on the same worlds
        record_evaluation(record, evaluate(average.model, cfg, val), step=0, started=started,
                          losses=[math.nan], shown=SHOWN)  # fmt: skip
    for step in range(1, args.steps + 1):
        batch = draw_batch(train, cfg.optim.batch_size, strides, rng, offsets)
        terms = train_step(model, optimizer, batch, generator=generator,
                           grad_clip_norm=cfg.optim.grad_clip_norm)  # fmt: skip
        scheduler.step()
        average.update(model)
        losses.append(terms["loss"])
        if step % args.eval_every == 0 or step == args.steps:
            record_evaluation(record, evaluate(average.model, cfg, val), step=step,
                              started=started, losses=losses, shown=SHOWN)  # fmt: skip
    if args.save_checkpoint:
        save_probe_state(args.save_checkpoint, model, optimizer, scheduler, average, cfg,
                         steps=args.steps)  # fmt: skip
    if args.loss_scan:
        record["loss_scan"] = {"scales": SCAN_SCALES}
        for stride in (1, 2):
            scan = loss_scan(average.model, val, stride)
            record["loss_scan"][f"stride {stride}"] = scan
            for name, values in scan.items():
                rel = ", ".join(f"{s}: {v / values[SCAN_SCALES.index(1.0)]:.3f}"
                                for s, v in zip(SCAN_SCALES, values, strict=True))  # fmt: skip
                print(f"{args.name} loss scan, stride {stride}, {name} (relative to the "
                      f"truth): {rel}", flush=True)  # fmt: skip
        (OUT / f"{args.name}.json").write_text(json.dumps(record, indent=1, default=float))
    return 0
