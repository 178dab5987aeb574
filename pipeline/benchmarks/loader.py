"""Loader throughput against what training consumes, at the ``cpu`` preset, side by side.

Synthetic fleet sessions (320x320 JPEGs) are ingested into shards, then measured on the same
shards: the shard loader alone (decode, resize to 128x128, K scaling, batching) with 1 and 2
worker processes, and single-process training steps of the ``cpu`` preset fed by that loader.
Target: the loader delivers at least 3x the samples/s that training consumes.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

from pipeline.benchmarks.common import make_bench_shards, samples_per_second
from pipeline.build import build_optimizer, build_sfm_model
from pipeline.config import load_config
from pipeline.dataset import make_train_loader, shard_urls
from pipeline.runtime import tune_cpu_runtime
from pipeline.train_loop import train_step

TARGET_RATIO = 3.0


def benchmark_loader(quick: bool) -> str:
    tune_cpu_runtime()
    cfg = load_config("cpu")
    batch, height, width = cfg.optim.batch_size, cfg.data.height, cfg.data.width
    num_batches = 10 if quick else 30
    with tempfile.TemporaryDirectory(prefix="bench_loader_") as tmp:
        out = make_bench_shards(Path(tmp), 2 if quick else 4, 40 if quick else 60)
        urls, _ = shard_urls(out, "train")

        def loader(workers: int):
            return make_train_loader(
                urls,
                rank=0,
                world_size=1,
                batch_size=batch,
                num_batches=num_batches,
                height=height,
                width=width,
                num_workers=workers,
                seed=0,
            )

        rates = {
            workers: samples_per_second(loader(workers), num_batches, batch) for workers in (1, 2)
        }
        torch.manual_seed(0)
        model = build_sfm_model(cfg)
        optimizer = build_optimizer(cfg, model)
        generator = torch.Generator().manual_seed(0)
        batches = list(loader(2))
        for b in batches[:2]:  # warm-up: kernel selection, heap growth
            train_step(model, optimizer, b, generator=generator)
        start = time.perf_counter()
        for b in batches[2:]:
            train_step(model, optimizer, b, generator=generator)
        train_rate = (len(batches) - 2) * batch / (time.perf_counter() - start)

    lines = [
        f"`cpu` preset: batch {batch}, {height}x{width} network input from 320x320 shard JPEGs; "
        f"{num_batches} batches per measurement; training single-process (2 threads).",
        "",
        "| what | samples/s |",
        "|---|---|",
        f"| loader, 1 worker process | {rates[1]:.1f} |",
        f"| loader, 2 worker processes | {rates[2]:.1f} |",
        f"| training (train_step) | {train_rate:.1f} |",
        "",
    ]
    ratio = rates[2] / train_rate
    verdict = "met" if ratio >= TARGET_RATIO else "NOT met"
    lines.append(
        f"Loader (2 workers) / training = {ratio:.1f}x, target >= {TARGET_RATIO:.0f}x: "
        f"{verdict}. The loader here competes with nothing; during training its "
        "workers share the 2 cores with the step."
    )
    return "\n".join(lines)
