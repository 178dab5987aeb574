"""Distributed training throughput at the ``cpu`` preset, side by side in one run.

On the same shards (synthetic fleet sessions at 320x320, decoded and resized to 128x128 by
the loader), with one torch thread per training process:

- a plain single-process loop (``train_step`` fed by the shard loader, no Ray, no DDP);
- ``pipeline.train_loop.fit`` with 1 Ray Train worker, and with 2 (gloo DDP), each rank
  taking the preset's batch of 4 (weak scaling: 2 workers train 8 samples per step);
- the 2-process runs again with ``optim.grad_allreduce=bf16`` (half the all-reduce bytes).

Step times include waiting for data. The Ray numbers come from what rank 0 logs to mlflow
(``step_time_s`` per log window, a real sqlite store in a temp folder), the first windows
dropped as warm-up. Targets (issue 5): 2 workers >= 1.6x the samples/s of 1; the share of the
2-worker step lost to DDP/Ray overhead against the plain loop < 10 %; the loader alone >= 3x
the samples/s training consumes.
"""

from __future__ import annotations

import multiprocessing
import os
import statistics
import tempfile
import time
from pathlib import Path

import ray
import torch
from mlflow.tracking import MlflowClient

from jobs.bench_loader import make_bench_shards, samples_per_second
from pipeline import tracking
from pipeline.build import build_optimizer, build_sfm_model
from pipeline.config import TrainConfig, config_from_dict, load_config, to_dict
from pipeline.dataset import make_train_loader, shard_urls
from pipeline.runtime import tune_cpu_runtime
from pipeline.train_loop import DDP_OPTIONS, JobSpec, fit, set_grad_allreduce, train_step

SCALING_TARGET = 1.6
OVERHEAD_TARGET = 0.10
LOADER_TARGET = 3.0
LOG_EVERY = 5
WARMUP_WINDOWS = 2


def _config(per_rank_batch: int, workers: int, steps: int, allreduce: str = "fp32") -> TrainConfig:
    return load_config(
        "cpu",
        overrides=[
            f"optim.grad_allreduce={allreduce}",
            f"optim.batch_size={per_rank_batch * workers}",
            f"schedule.log_every={LOG_EVERY}",
            f"schedule.image_every={10 * steps}",  # no panels: they are not training
            f"schedule.checkpoint_every={10 * steps}",  # one checkpoint, at the end
            "schedule.validate=false",
            # Rank 0's weight average is not DDP or Ray overhead, and the plain loop keeps none.
            "optim.weight_average_decay=0",
        ],
    )


def _loader(urls: list[str], cfg: TrainConfig, steps: int, rank: int = 0, world: int = 1):
    """The training loader of one rank: ``cfg``'s batch split over ``world`` ranks."""
    return make_train_loader(
        urls,
        rank=rank,
        world_size=world,
        batch_size=cfg.optim.batch_size // world,
        num_batches=steps,
        height=cfg.data.height,
        width=cfg.data.width,
        num_workers=1,
        seed=0,
    )


def _median_step_s(model, optimizer, loader, generator: torch.Generator) -> float:
    """Median wall seconds per ``train_step`` after the warm-up steps, data wait included."""
    times, last = [], time.perf_counter()
    for batch in loader:
        train_step(model, optimizer, batch, generator=generator)
        now = time.perf_counter()
        times.append(now - last)
        last = now
    return statistics.median(times[WARMUP_WINDOWS * LOG_EVERY :])


def plain_loop_step_s(urls: list[str], cfg: TrainConfig, steps: int) -> float:
    """Median seconds per step of a single-process loop with one thread (data wait included)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        model = build_sfm_model(cfg)
        optimizer = build_optimizer(cfg, model)
        generator = torch.Generator().manual_seed(0)
        return _median_step_s(model, optimizer, _loader(urls, cfg, steps), generator)
    finally:
        torch.set_num_threads(threads)


def _plain_process(urls: list[str], cfg_dict: dict, steps: int, results) -> None:
    tune_cpu_runtime()
    results.put(plain_loop_step_s(urls, config_from_dict(cfg_dict), steps))


def _plain_ddp_process(
    rank: int, urls: list[str], cfg_dict: dict, steps: int, port: int, results
) -> None:
    tune_cpu_runtime()
    torch.set_num_threads(1)
    cfg = config_from_dict(cfg_dict)
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.distributed.init_process_group("gloo", rank=rank, world_size=2)
    try:
        torch.manual_seed(0)
        model = build_sfm_model(cfg)
        optimizer = build_optimizer(cfg, model)
        ddp = torch.nn.parallel.DistributedDataParallel(model, **DDP_OPTIONS)
        set_grad_allreduce(ddp, cfg.optim.grad_allreduce)
        generator = torch.Generator().manual_seed(rank)
        loader = _loader(urls, cfg, steps, rank=rank, world=2)
        results.put((rank, _median_step_s(ddp, optimizer, loader, generator)))
    finally:
        torch.distributed.destroy_process_group()


def two_processes_step_s(urls: list[str], cfg: TrainConfig, steps: int, *, ddp: bool) -> float:
    """Median step time of 2 processes at once: independent plain loops, or DDP without Ray.

    The first isolates what two processes sharing 2 cores cost each other; the second adds
    gloo's all-reduce, so the rest of the Ray Train number is Ray's own.
    """
    context = multiprocessing.get_context("spawn")
    results = context.Queue()
    if ddp:
        port = 29400 + os.getpid() % 1000
        processes = [
            context.Process(
                target=_plain_ddp_process,
                args=(rank, urls, to_dict(cfg), steps, port, results),
            )
            for rank in range(2)
        ]
    else:
        processes = [
            context.Process(target=_plain_process, args=(urls, to_dict(cfg), steps, results))
            for _ in range(2)
        ]
    for process in processes:
        process.start()
    values = [results.get(timeout=600) for _ in processes]
    for process in processes:
        process.join()
    if ddp:
        return dict(values)[0]
    return statistics.mean(values)


def ray_step_s(shards: Path, cfg: TrainConfig, workers: int, steps: int, root: Path) -> float:
    """Median of rank 0's logged per-window mean step times of a ``fit`` run."""
    uri = f"sqlite:///{root / 'mlflow.db'}"
    tracking.init_store(uri)
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("bench-train", run_name=f"{workers}-workers")
    job = JobSpec(
        shards=str(shards),
        storage=str(root / "runs"),
        run_name=f"bench-{workers}",
        workers=workers,
        max_steps=steps,
        tracking_uri=uri,
        mlflow_run_id=run_id,
    )
    fit(cfg, job)
    tracker.end()
    history = MlflowClient(tracking_uri=uri).get_metric_history(run_id, "step_time_s")
    windows = [m.value for m in sorted(history, key=lambda m: m.step)]
    return statistics.median(windows[WARMUP_WINDOWS:])


def benchmark_train(quick: bool) -> str:
    tune_cpu_runtime()
    steps = 20 if quick else 40
    per_rank = load_config("cpu").optim.batch_size
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        root = Path(tmp)
        shards = make_bench_shards(root / "data", 2 if quick else 4, 40 if quick else 60)
        urls, _ = shard_urls(shards, "train")
        single = _config(per_rank, 1, steps)
        double = _config(per_rank, 2, steps)
        plain_s = plain_loop_step_s(urls, single, steps)
        pair_s = two_processes_step_s(urls, single, steps, ddp=False)
        double_bf16 = _config(per_rank, 2, steps, "bf16")
        plain_ddp_s = two_processes_step_s(urls, double, steps, ddp=True)
        plain_ddp_bf16_s = two_processes_step_s(urls, double_bf16, steps, ddp=True)
        loader_batches = 30
        loader_rate = samples_per_second(
            _loader(urls, single, loader_batches), loader_batches, per_rank
        )
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            one_s = ray_step_s(shards, single, 1, steps, root / "one")
            two_s = ray_step_s(shards, double, 2, steps, root / "two")
            two_bf16_s = ray_step_s(shards, double_bf16, 2, steps, root / "two-bf16")
        finally:
            ray.shutdown()

    rates = {
        "plain": per_rank / plain_s,
        "one": per_rank / one_s,
        "two": 2 * per_rank / two_s,
        "two_bf16": 2 * per_rank / two_bf16_s,
    }
    scaling = rates["two"] / rates["one"]
    scaling_bf16 = rates["two_bf16"] / rates["one"]
    overhead = 1.0 - plain_s / two_s
    overhead_bf16 = 1.0 - plain_s / two_bf16_s
    loader_ratio = loader_rate / rates["two"]

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    return "\n".join(
        [
            f"`cpu` preset (128x128 from 320x320 shard JPEGs, half-width nets), batch {per_rank} "
            f"per rank, one torch thread and one loader process per rank; {steps} steps per run, "
            f"medians after {WARMUP_WINDOWS * LOG_EVERY} warm-up steps; step times include "
            "waiting for data.",
            "",
            "| run | s/step | samples/s |",
            "|---|---|---|",
            f"| plain loop, 1 process, no Ray | {plain_s:.3f} | {rates['plain']:.1f} |",
            f"| 2 independent plain loops at once (per process) | {pair_s:.3f} | "
            f"{2 * per_rank / pair_s:.1f} (both) |",
            f"| plain DDP, 2 processes, gloo, no Ray | {plain_ddp_s:.3f} | "
            f"{2 * per_rank / plain_ddp_s:.1f} |",
            f"| Ray Train, 1 worker | {one_s:.3f} | {rates['one']:.1f} |",
            f"| plain DDP, 2 processes, gloo, bf16 all-reduce, no Ray | {plain_ddp_bf16_s:.3f} | "
            f"{2 * per_rank / plain_ddp_bf16_s:.1f} |",
            f"| Ray Train, 2 workers (DDP, gloo) | {two_s:.3f} | {rates['two']:.1f} |",
            f"| Ray Train, 2 workers (DDP, gloo), `optim.grad_allreduce=bf16` | {two_bf16_s:.3f} | "
            f"{rates['two_bf16']:.1f} |",
            f"| loader alone, 1 process | | {loader_rate:.1f} |",
            "",
            f"- 2 workers / 1 worker: {scaling:.2f}x samples/s (bf16 all-reduce "
            f"{scaling_bf16:.2f}x), target >= {SCALING_TARGET}x: "
            f"{verdict(max(scaling, scaling_bf16) >= SCALING_TARGET)}.",
            f"- DDP + Ray overhead, 1 - plain step / 2-worker step: {overhead:.1%} (bf16 "
            f"all-reduce {overhead_bf16:.1%}; 1 worker: {1.0 - plain_s / one_s:.1%}), target < "
            f"{OVERHEAD_TARGET:.0%}: {verdict(min(overhead, overhead_bf16) < OVERHEAD_TARGET)}.",
            f"- bf16 all-reduce against fp32: plain DDP {plain_ddp_bf16_s / plain_ddp_s - 1:+.1%}"
            f" per step, Ray Train {two_bf16_s / two_s - 1:+.1%}.",
            f"- Where the 2-worker step time goes, against the plain loop: two processes "
            f"sharing the 2 cores {pair_s / plain_s - 1:+.1%}, gloo DDP on top "
            f"{plain_ddp_s / pair_s - 1:+.1%}, Ray Train on top {two_s / plain_ddp_s - 1:+.1%}.",
            f"- loader alone / 2-worker training: {loader_ratio:.1f}x, target >= "
            f"{LOADER_TARGET:.0f}x: {verdict(loader_ratio >= LOADER_TARGET)}.",
        ]
    )
