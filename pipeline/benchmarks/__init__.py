"""The benchmarks behind ``jobs/benchmark.py``: one module each, what they share in ``common``.

``run_benchmark`` runs one by its subcommand name and returns the title and body of its
BENCHMARKS.md section; each benchmark's module (and what it imports) loads only when it runs.
The learning benchmark (``learning``, with ``learning_worlds``, ``learning_runs``,
``learning_scores`` and ``learning_report``) takes more arguments and is called by
``jobs/benchmark.py`` itself.
"""

from __future__ import annotations

import argparse


def run_benchmark(args: argparse.Namespace) -> tuple[str, str | None]:
    """(section title, Markdown body) of benchmark ``args.name``; body None: nothing measured."""
    if args.name == "model":
        from pipeline.benchmarks.model import benchmark_model

        title, body = "Training step (model)", benchmark_model(args.presets, args.repeats)
    elif args.name == "synth":
        from pipeline.benchmarks.synth import benchmark_synth

        title, body = "Synthetic world rendering (synth)", benchmark_synth(args.quick)
    elif args.name == "metrics":
        from pipeline.benchmarks.metrics import benchmark_metrics

        title, body = "Odometry metrics (metrics)", benchmark_metrics()
    elif args.name == "dedup":
        from pipeline.benchmarks.dedup import benchmark_dedup

        title, body = "Ingest dedup: calibration and speed (dedup)", benchmark_dedup(args.quick)
    elif args.name == "ingest":
        from pipeline.benchmarks.ingest import benchmark_ingest

        title, body = "Ingest throughput (ingest)", benchmark_ingest(args.quick)
    elif args.name == "loader":
        from pipeline.benchmarks.loader import benchmark_loader

        title, body = "Shard loader vs training (loader)", benchmark_loader(args.quick)
    elif args.name == "gpu":
        from pipeline.benchmarks.gpu import benchmark_gpu

        title, body = "GPU: CUDA/NCCL path and the paper step (gpu)", benchmark_gpu(args.quick)
    elif args.name == "scale":
        from pipeline.benchmarks.scale import benchmark_scale

        title, body = "Ingest at scale (scale)", benchmark_scale(args.frames, args.quick)
    elif args.name == "infer":
        from pipeline.benchmarks.infer import benchmark_infer

        title, body = "Pose inference speed (infer)", benchmark_infer(args.quick)
    else:
        from pipeline.benchmarks.train import benchmark_train

        title, body = "Distributed training throughput (train)", benchmark_train(args.quick)
    return title, body
