"""Distributed training throughput at the ``cpu`` preset, side by side in one run.

On the same shards (synthetic fleet sessions at 320x320, decoded and resized to 128x128 by
the loader), with one torch thread per training process, each rank taking the preset's batch
of 4 (weak scaling: 2 workers train 8 samples per step):

- without Ray, two gloo processes interleave, block by block, the plain single-process loop
  (rank 0 alone), two independent loops at once, and DDP: what sharing the machine costs and
  what the all-reduce adds on top, fp32 and ``optim.grad_allreduce=bf16``;
- in rounds, the plain loop then ``pipeline.train_loop.fit`` with 1 Ray Train worker and with
  2 (gloo DDP, fp32 and bf16), one more plain loop at the end: each round's Ray runs are read
  against the plain loops around them.

This machine's speed drifts by up to 2x within a minute (another tenant of the host, not
this process), so runs measured one after the other compare noise; interleaving makes the
drift slow every compared mode alike. Step times include waiting for data. The Ray numbers
come from what rank 0 logs to mlflow (``step_time_s`` per log window, a real sqlite store in
a temp folder), the first windows dropped as warm-up. Targets: 2 workers >= 1.6x
the samples/s of 1; the share of the 2-worker step lost to DDP/Ray overhead against the plain
loop < 10 %; the loader alone >= 3x the samples/s training consumes.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import statistics
import tempfile
import time
from pathlib import Path

import ray
import torch

from pipeline import tracking
from pipeline.benchmarks.common import make_bench_shards, samples_per_second
from pipeline.build import build_optimizer, build_sfm_model
from pipeline.config import TrainConfig, config_from_dict, load_config, to_dict
from pipeline.dataset import make_train_loader, shard_urls
from pipeline.metric_names import logged_name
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


INTERLEAVED_MODES = ("solo", "pair", "ddp")


def _interleaved_process(
    rank: int, urls: list[str], cfg_dict: dict, rounds: int, block: int, port: int, results
) -> None:
    """One of two gloo ranks cycling through ``INTERLEAVED_MODES`` in blocks of ``block`` steps.

    ``solo``: rank 0 steps alone while rank 1 waits at a barrier (the plain single-process
    loop); ``pair``: both step without communicating (two independent loops sharing the
    machine); ``ddp``: both step with DDP's gradient all-reduce. Every step is the real
    ``train_step`` through the same DDP wrapper (``no_sync`` for the first two), fed by the
    rank's own loader process, so the modes differ only in who runs and what is exchanged.
    """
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
        steps = WARMUP_WINDOWS * LOG_EVERY + rounds * len(INTERLEAVED_MODES) * block
        batches = iter(_loader(urls, cfg, steps, rank=rank, world=2))

        def timed_step(mode: str) -> float:
            started = time.perf_counter()
            batch = next(batches)  # waiting for data counts, as in training
            with contextlib.nullcontext() if mode == "ddp" else ddp.no_sync():
                train_step(ddp, optimizer, batch, generator=generator)
            return time.perf_counter() - started

        for _ in range(WARMUP_WINDOWS * LOG_EVERY):
            timed_step("ddp")
        times: dict[str, list[float]] = {mode: [] for mode in INTERLEAVED_MODES}
        idle_cpu_s, idle_wall_s = 0.0, 0.0
        for _ in range(rounds):
            for mode in INTERLEAVED_MODES:
                torch.distributed.barrier()
                if mode == "solo" and rank == 1:
                    # Waiting must leave the machine to rank 0, as a single process has it.
                    cpu, wall = time.process_time(), time.perf_counter()
                    torch.distributed.barrier()
                    idle_cpu_s += time.process_time() - cpu
                    idle_wall_s += time.perf_counter() - wall
                    continue
                times[mode] += [timed_step(mode) for _ in range(block)]
                if mode == "solo":
                    torch.distributed.barrier()
        medians = {mode: statistics.median(values) for mode, values in times.items() if values}
        results.put((rank, medians, idle_cpu_s / idle_wall_s if idle_wall_s else 0.0))
    finally:
        torch.distributed.destroy_process_group()


def interleaved_step_s(
    urls: list[str], cfg: TrainConfig, *, rounds: int, block: int
) -> tuple[dict[str, float], float]:
    """Rank 0's median step seconds per ``INTERLEAVED_MODES`` mode, and rank 1's CPU share
    while it waits out the solo blocks (near 0: the solo steps had the machine alone).

    The modes alternate every ``block`` steps for ``rounds`` rounds in the same two
    processes, so a machine whose speed drifts over minutes (seen here: the same step 0.57 s
    and 1.08 s within one minute) slows every mode alike and their ratios stay meaningful.
    """
    context = multiprocessing.get_context("spawn")
    results = context.Queue()
    port = 29400 + os.getpid() % 1000
    processes = [
        context.Process(
            target=_interleaved_process,
            args=(rank, urls, to_dict(cfg), rounds, block, port, results),
        )
        for rank in range(2)
    ]
    for process in processes:
        process.start()
    values = {rank: (medians, idle) for rank, medians, idle in
              (results.get(timeout=1800) for _ in processes)}  # fmt: skip
    for process in processes:
        process.join()
    return values[0][0], values[1][1]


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
    history = tracker.client.get_metric_history(run_id, logged_name("step_time_s"))
    windows = [m.value for m in sorted(history, key=lambda m: m.step)]
    return statistics.median(windows[WARMUP_WINDOWS:])


def _ray_rounds(
    urls: list[str],
    shards: Path,
    single: TrainConfig,
    runs: dict[str, tuple[TrainConfig, int]],
    rounds: int,
    steps: int,
    root: Path,
) -> list[dict[str, float]]:
    """Per round: the plain loop on ``single``, then each Ray Train run of ``runs`` (name ->
    config and worker count); one more plain loop at the end. Each round's ``plain`` is the
    mean of the plain loops before and after it, the reference its Ray runs are read against
    (a drifting machine moves them together)."""
    plain = [plain_loop_step_s(urls, single, steps)]
    measured = []
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        for index in range(rounds):
            row = {}
            for name, (cfg, workers) in runs.items():
                row[name] = ray_step_s(shards, cfg, workers, steps, root / f"{index}-{name}")
            measured.append(row)
            plain.append(plain_loop_step_s(urls, single, steps))
    finally:
        ray.shutdown()
    return [
        {"plain": (plain[index] + plain[index + 1]) / 2, **row}
        for index, row in enumerate(measured)
    ]


def benchmark_train(quick: bool) -> str:
    tune_cpu_runtime()
    steps = 20 if quick else 40
    rounds, block = (1, 2) if quick else (3, 4)
    interleaved_rounds = 2 if quick else 6
    per_rank = load_config("cpu").optim.batch_size
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        root = Path(tmp)
        shards = make_bench_shards(root / "data", 2 if quick else 4, 40 if quick else 60)
        urls, _ = shard_urls(shards, "train")
        single = _config(per_rank, 1, steps)
        double = _config(per_rank, 2, steps)
        double_bf16 = _config(per_rank, 2, steps, "bf16")
        interleaved = {
            name: interleaved_step_s(urls, cfg, rounds=interleaved_rounds, block=block)
            for name, cfg in (("fp32", double), ("bf16", double_bf16))
        }
        loader_batches = 30
        loader_rate = samples_per_second(
            _loader(urls, single, loader_batches), loader_batches, per_rank
        )
        runs = {"one": (single, 1), "two": (double, 2), "two_bf16": (double_bf16, 2)}
        ray_rows = _ray_rounds(urls, shards, single, runs, rounds, steps, root / "ray")

    def median_of(ratio) -> float:
        return statistics.median(ratio(row) for row in ray_rows)

    scaling = median_of(lambda r: 2 * r["one"] / r["two"])
    scaling_bf16 = median_of(lambda r: 2 * r["one"] / r["two_bf16"])
    overhead = median_of(lambda r: 1 - r["plain"] / r["two"])
    overhead_bf16 = median_of(lambda r: 1 - r["plain"] / r["two_bf16"])
    overhead_one = median_of(lambda r: 1 - r["plain"] / r["one"])
    two_rate = median_of(lambda r: 2 * per_rank / r["two"])
    loader_ratio = loader_rate / two_rate
    fp32, idle_cpu = interleaved["fp32"]
    bf16, _ = interleaved["bf16"]
    contention = fp32["pair"] / fp32["solo"]
    ddp_fp32 = fp32["ddp"] / fp32["pair"]
    ray_on_ddp = median_of(lambda r: r["two"] / r["plain"]) / (fp32["ddp"] / fp32["solo"])

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    def interleaved_row(label: str, medians: dict[str, float]) -> str:
        solo = medians["solo"]
        cells = [f"{medians[mode]:.3f} ({medians[mode] / solo - 1:+.1%})" for mode in
                 ("pair", "ddp")]  # fmt: skip
        return f"| {label} | {solo:.3f} | {' | '.join(cells)} |"

    def ray_row(index: int, row: dict[str, float]) -> str:
        return (
            f"| {index + 1} | {row['plain']:.3f} | {row['one']:.3f} | {row['two']:.3f} | "
            f"{row['two_bf16']:.3f} | {2 * row['one'] / row['two']:.2f}x | "
            f"{1 - row['plain'] / row['two']:.1%} |"
        )

    return "\n".join(
        [
            f"`cpu` preset (128x128 from 320x320 shard JPEGs, half-width nets), batch {per_rank} "
            "per rank, one torch thread and one loader process per rank; step times include "
            "waiting for data. This machine's speed drifts by up to 2x within a minute, so "
            "every comparison is made between runs interleaved in time.",
            "",
            f"**Without Ray, interleaved.** Two gloo processes cycle every {block} steps through: "
            "rank 0 alone while rank 1 waits (*plain loop*), both stepping without "
            "communication (*2 independent loops*), both under DDP (*DDP*); "
            f"{interleaved_rounds} rounds after {WARMUP_WINDOWS * LOG_EVERY} warm-up steps, "
            f"rank 0's median s/step (vs the plain loop). Rank 1 used {idle_cpu:.0%} of a core "
            "while waiting.",
            "",
            "| all-reduce | plain loop | 2 independent loops | DDP, gloo |",
            "|---|---|---|---|",
            interleaved_row("fp32", fp32),
            interleaved_row("bf16 (`optim.grad_allreduce=bf16`)", bf16),
            "",
            f"**Ray Train** (`pipeline.train_loop.fit`, rank 0's logged step times, {steps} steps "
            f"per run, medians after {WARMUP_WINDOWS * LOG_EVERY} warm-up steps); per round the "
            "plain loop is the mean of the plain runs before and after it (s/step):",
            "",
            "| round | plain loop | Ray 1 worker | Ray 2 workers | Ray 2 workers, bf16 | "
            "2 / 1 workers samples/s | overhead vs plain |",
            "|---|---|---|---|---|---|---|",
            *(ray_row(index, row) for index, row in enumerate(ray_rows)),
            f"| loader alone, 1 process | {loader_rate:.1f} samples/s | | | | | |",
            "",
            f"Medians over the {len(ray_rows)} rounds:",
            "",
            f"- 2 workers / 1 worker: {scaling:.2f}x samples/s (bf16 all-reduce "
            f"{scaling_bf16:.2f}x), target >= {SCALING_TARGET}x: "
            f"{verdict(max(scaling, scaling_bf16) >= SCALING_TARGET)}.",
            f"- DDP + Ray overhead, 1 - plain step / 2-worker step: {overhead:.1%} (bf16 "
            f"all-reduce {overhead_bf16:.1%}; 1 worker: {overhead_one:.1%}), target < "
            f"{OVERHEAD_TARGET:.0%}: {verdict(min(overhead, overhead_bf16) < OVERHEAD_TARGET)}.",
            f"- Where the 2-worker step goes, against the plain loop: two processes sharing "
            f"the machine {contention - 1:+.1%} (a ceiling of {2 / contention:.2f}x on the "
            f"2 / 1 ratio before any communication), gloo DDP on top {ddp_fp32 - 1:+.1%} "
            f"(bf16 all-reduce {bf16['ddp'] / bf16['pair'] - 1:+.1%}), Ray Train on top "
            f"{ray_on_ddp - 1:+.1%} (Ray rounds against the interleaved DDP ratio).",
            f"- loader alone / 2-worker training: {loader_ratio:.1f}x, target >= "
            f"{LOADER_TARGET:.0f}x: {verdict(loader_ratio >= LOADER_TARGET)}.",
        ]
    )
