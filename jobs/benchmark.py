"""Benchmarks: measure, print, and record the results in BENCHMARKS.md with their command.

    python jobs/benchmark.py model [--presets paper cpu] [--repeats 3]
    python jobs/benchmark.py synth [--quick]
    python jobs/benchmark.py metrics
    python jobs/benchmark.py dedup [--quick]
    python jobs/benchmark.py ingest [--quick]
    python jobs/benchmark.py loader [--quick]

Each subcommand replaces its own section of BENCHMARKS.md (between ``<!-- bench:NAME -->``
markers), so re-running one benchmark never loses another's numbers. Numbers that are
compared are measured side by side in one run, as ratios where possible.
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
import datetime
import os
import platform
import re
import shlex
import statistics
import subprocess
import time
from collections.abc import Callable

import torch

from pipeline.checkpoint import code_version

REPO = Path(__file__).resolve().parents[1]
BENCHMARKS_MD = REPO / "BENCHMARKS.md"
HEADER = "# Benchmarks\n\nEvery section is written by `jobs/benchmark.py`; its command is given.\n"


def median_seconds(fn: Callable[[], object], *, repeats: int, warmup: int) -> float:
    """Median wall time of ``repeats`` calls of ``fn`` after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def machine_line() -> str:
    return (
        f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads), Python {platform.python_version()}"
    )


# Where the code a benchmark measures lives (data, docs and BENCHMARKS.md itself do not count).
CODE_DIRS = ("models", "pipeline", "ingest", "jobs", "infra", "pyproject.toml")


def code_line(repo: Path = REPO) -> str:
    """The commit being measured (``code_version``), marked when tracked code differs from it."""
    commit = code_version(repo)
    if commit == "unknown":
        return "unknown (not a git checkout)"
    try:
        changed = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", *CODE_DIRS],
            capture_output=True,
            text=True,
            cwd=repo,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return f"{commit[:12]} with uncommitted changes" if changed else commit[:12]


def write_section(
    name: str,
    title: str,
    body: str,
    command: str,
    path: Path = BENCHMARKS_MD,
    *,
    code_at_start: str | None = None,
) -> None:
    """Replace (or append) the section ``name`` of BENCHMARKS.md.

    ``code_at_start``: ``code_line()`` when the measurement began; a long benchmark's
    subprocesses import the code as it is when they start, so a change in between is named.
    """
    today = datetime.date.today().isoformat()
    code = code_line()
    if code_at_start is not None and code_at_start != code:
        code = f"{code_at_start}, but the code changed during the run (now {code})"
    section = (
        f"<!-- bench:{name} -->\n## {title}\n\n"
        f"Command: `{command}`  \nMeasured {today} on {machine_line()}; code {code}.\n\n"
        f"{body.strip()}\n<!-- /bench:{name} -->"
    )
    text = path.read_text() if path.exists() else HEADER
    pattern = re.compile(rf"<!-- bench:{name} -->.*?<!-- /bench:{name} -->", re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _: section, text)
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.write_text(text.rstrip("\n") + "\n")


def seed_list(text: str) -> tuple[int, ...]:
    """``--seeds 1,2,3`` as a tuple of ints (argparse type)."""
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integer seeds such as 1,2,3, got {text!r}"
        ) from None


def main_run_entry(text: str) -> tuple[int | None, str]:
    """``--main-run RUN_ID`` or ``--main-run SEED=RUN_ID`` as (seed or None, run id)."""
    seed, sep, run_id = text.rpartition("=")
    if not sep:
        return None, text
    try:
        return int(seed), run_id
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected RUN_ID or SEED=RUN_ID with an integer seed, got {text!r}"
        ) from None


def main_run_map(entries: list[tuple[int | None, str]]) -> dict[int | None, str]:
    """The ``--main-run`` entries by seed; a seed given twice is an error."""
    runs: dict[int | None, str] = {}
    for seed, run_id in entries:
        if seed in runs:
            where = "without a seed" if seed is None else f"for seed {seed}"
            raise ValueError(f"two --main-run {where}: {runs[seed]} and {run_id}")
        runs[seed] = run_id
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="name", required=True)
    model = sub.add_parser("model", help="training-step time, memory, warp+loss share")
    model.add_argument("--presets", nargs="+", default=["paper", "cpu"])
    model.add_argument("--repeats", type=int, default=3, help="timed steps per measurement")
    synth = sub.add_parser("synth", help="synthetic world rendering speed")
    synth.add_argument("--quick", action="store_true")
    metrics = sub.add_parser("metrics", help="time to compute every odometry metric (seq 00)")
    dedup = sub.add_parser("dedup", help="JPEG payload dedup: calibration sweep and speed")
    dedup.add_argument("--quick", action="store_true")
    ingest = sub.add_parser("ingest", help="ingest throughput vs tar, OpenCV, 1 vs 2 workers")
    ingest.add_argument("--quick", action="store_true")
    loader = sub.add_parser("loader", help="shard loader samples/s vs training at cpu preset")
    loader.add_argument("--quick", action="store_true")
    train = sub.add_parser("train", help="Ray Train samples/s: 1 vs 2 workers, DDP overhead")
    train.add_argument("--quick", action="store_true")
    infer = sub.add_parser("infer", help="pose inference frames/s at 320x320 (paper preset)")
    infer.add_argument("--quick", action="store_true")
    gpu = sub.add_parser("gpu", help="on a GPU machine: CUDA/NCCL check, paper step fp32/tf32/bf16")
    gpu.add_argument("--quick", action="store_true")
    scale = sub.add_parser("scale", help="ingest of 100k+ frames: frames/s, flat memory")
    scale.add_argument("--frames", type=int, default=100_000)
    scale.add_argument("--quick", action="store_true")
    learning = sub.add_parser("learning", help="learned model vs baselines, the paper's ablation")
    learning.add_argument("--quick", action="store_true", help="a plumbing check (minutes)")
    learning.add_argument("--steps", type=int, default=None, help="steps of the main run")
    learning.add_argument(
        "--arm-steps", type=int, default=None, help="steps per ablation arm (0: no ablation)"
    )
    learning.add_argument(
        "--sweep-steps", type=int, default=0, help="steps per augmentation-sweep arm (0: no sweep)"
    )
    learning.add_argument(
        "--train-worlds", type=int, default=None, help="synthetic training worlds (default 12)"
    )
    learning.add_argument(
        "--seeds",
        type=seed_list,
        default=(),
        metavar="S1,S2,...",
        help="train the main run once per seed (the arms take the first); default: one run",
    )
    learning.add_argument(
        "--main-run",
        type=main_run_entry,
        action="append",
        default=[],
        metavar="RUN_ID",
        help="score this earlier main run (mlflow run id) instead of training it again; with "
        "--seeds as SEED=RUN_ID (repeatable; seeds without one are trained)",
    )
    learning.add_argument(
        "--reuse",
        action="append",
        default=[],
        metavar="ARM=RUN_ID",
        help="score this earlier run (mlflow run id) of an ablation or sweep arm instead of "
        "training it again (repeatable)",
    )
    learning.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for every run alike (repeatable)",
    )
    for p in (model, synth, metrics, dedup, ingest, loader, train, infer, learning, scale, gpu):
        p.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    command = "python jobs/benchmark.py " + shlex.join(argv if argv is not None else sys.argv[1:])
    code_at_start = code_line()

    if args.name == "model":
        from jobs.bench_model import benchmark_model

        title, body = "Training step (model)", benchmark_model(args.presets, args.repeats)
    elif args.name == "synth":
        from jobs.bench_synth import benchmark_synth

        title, body = "Synthetic world rendering (synth)", benchmark_synth(args.quick)
    elif args.name == "metrics":
        from jobs.bench_metrics import benchmark_metrics

        title, body = "Odometry metrics (metrics)", benchmark_metrics()
    elif args.name == "dedup":
        from jobs.bench_dedup import benchmark_dedup

        title, body = "Ingest dedup: calibration and speed (dedup)", benchmark_dedup(args.quick)
    elif args.name == "ingest":
        from jobs.bench_ingest import benchmark_ingest

        title, body = "Ingest throughput (ingest)", benchmark_ingest(args.quick)
    elif args.name == "loader":
        from jobs.bench_loader import benchmark_loader

        title, body = "Shard loader vs training (loader)", benchmark_loader(args.quick)
    elif args.name == "learning":
        from jobs.bench_learning import benchmark_learning

        title = "Learning: the model against baselines, and the ablation (learning)"
        body = benchmark_learning(
            args.quick,
            args.steps,
            args.arm_steps,
            args.sweep_steps,
            train_worlds=args.train_worlds,
            overrides=tuple(args.set),
            main_runs=main_run_map(args.main_run),
            reuse=dict(item.split("=", 1) for item in args.reuse),
            seeds=args.seeds,
        )
    elif args.name == "gpu":
        from jobs.bench_gpu import benchmark_gpu

        title, body = "GPU: CUDA/NCCL path and the paper step (gpu)", benchmark_gpu(args.quick)
        if body is None:
            return 1
    elif args.name == "scale":
        from jobs.bench_scale import benchmark_scale

        title, body = "Ingest at scale (scale)", benchmark_scale(args.frames, args.quick)
    elif args.name == "infer":
        from jobs.bench_infer import benchmark_infer

        title, body = "Pose inference speed (infer)", benchmark_infer(args.quick)
    else:
        from jobs.bench_train import benchmark_train

        title, body = "Distributed training throughput (train)", benchmark_train(args.quick)
    print(body)
    if not args.no_write:
        write_section(args.name, title, body, command, code_at_start=code_at_start)
        print(f"\nwritten to {BENCHMARKS_MD}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
