"""Benchmarks: measure, print, and record the results in BENCHMARKS.md with their command.

    python jobs/benchmark.py model [--presets paper cpu] [--repeats 3]
    python jobs/benchmark.py synth [--quick]
    python jobs/benchmark.py metrics
    python jobs/benchmark.py dedup [--quick]
    python jobs/benchmark.py ingest [--quick]
    python jobs/benchmark.py loader [--quick]
    python jobs/benchmark.py learning [--steps N] [--seeds 1,2] [--arm-steps N] ...
    python jobs/benchmark.py probe --name NAME --steps N [--set KEY=VALUE] ...   (no section)
    python jobs/benchmark.py tower-probe --name NAME [--set pose_net.KEY=VALUE] ... (no section)
    python jobs/benchmark.py objective-scan --name NAME [--checkpoint DIR] ...      (no section)
    python jobs/benchmark.py tower-response --name NAME --checkpoint DIR ...       (no section)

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
import shlex

from pipeline.benchmarks import run_benchmark
from pipeline.benchmarks.common import (
    BENCHMARKS_MD,
    LR_STEP_SHARE,
    code_line,
    main_run_entry,
    main_run_map,
    seed_list,
    write_section,
)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["probe"]:  # a research probe: no BENCHMARKS.md section (its own --help)
        from pipeline.benchmarks.probe import main as probe

        return probe(argv[1:])
    if argv[:1] == ["tower-probe"]:  # the supervised pose-tower probe: no section either
        from pipeline.benchmarks.tower_probe import main as tower_probe

        return tower_probe(argv[1:])
    if argv[:1] == ["objective-scan"]:  # the loss around the true motion: no section either
        from pipeline.benchmarks.objective_scan import main as objective_scan

        return objective_scan(argv[1:])
    if argv[:1] == ["tower-response"]:  # each pose tower's answer against the stride: none
        from pipeline.benchmarks.tower_response import main as tower_response

        return tower_response(argv[1:])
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
        "--train-worlds", type=int, default=None, help="synthetic training worlds (default 48)"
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
    learning.add_argument(
        "--lr-step-share",
        type=float,
        default=LR_STEP_SHARE,
        metavar="SHARE",
        help="the learning rate is multiplied by optim.lr_gamma every this share of each run "
        "(0.8: once, late in the run)",
    )
    for p in (model, synth, metrics, dedup, ingest, loader, train, infer, learning, scale, gpu):
        p.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    command = "python jobs/benchmark.py " + shlex.join(argv if argv is not None else sys.argv[1:])
    code_at_start = code_line()

    if args.name == "learning":
        from pipeline.benchmarks.learning import benchmark_learning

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
            command=command,
            code=code_at_start,
            write=not args.no_write,
            lr_step_share=args.lr_step_share,
        )
    else:
        title, body = run_benchmark(args)
        if body is None:
            return 1
    print(body)
    if not args.no_write:
        write_section(args.name, title, body, command, code_at_start=code_at_start)
        print(f"\nwritten to {BENCHMARKS_MD}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
