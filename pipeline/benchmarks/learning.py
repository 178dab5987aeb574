"""Does it learn? The two-stream model against honest baselines, and the paper's ablation.

    python jobs/benchmark.py learning [--quick] [--steps N] [--seeds 1,2] [--arm-steps N]
                                      [--sweep-steps N] [--train-worlds N] [--set KEY=VALUE]
                                      [--main-run SEED=ID ...] [--reuse ARM=ID ...]
                                      [--lr-step-share SHARE]

Data (generated, nothing downloaded; ``learning_worlds``): 48 training worlds on KITTI paths,
3 validation worlds for choosing settings (``python jobs/benchmark.py probe`` scores on them), and 8
held-out test worlds over four paths and two world seeds, used only for the final tables.
The training shards carry snippets at strides 1 and 2 (``ingest --snippet-strides 1,2``).

Every run trains with ``jobs/pretrain.py --workers 2`` and its configuration files
(``infra/experiments``): the main arm (``learning-main.toml``, the paper's two-stream model)
once per seed, for ``--steps``; the paper's Table 4 ablation (RGB-only, without patches) for
``--arm-steps``; the augmentation sweep for ``--sweep-steps`` (0 leaves either out). Each is
scored at its last checkpoint, world by world (``learning_scores``), against zero motion, a
constant straight-ahead step and a constant depth. The report (``learning_report``) gives the
pose errors as ratios to straight-ahead, pooled and their spread over the test worlds, checks
the main arm against its bars at every seed, and writes ``docs/learning.json`` and
``docs/learning_curves.png``; the tables and figure are also logged to a ``summary`` run of the
mlflow experiment ``learning-benchmark``, beside the training runs.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from ingest.run import ingest_sequential
from ingest.session import IngestOptions
from pipeline import tracking
from pipeline.benchmarks import learning_worlds as worlds
from pipeline.benchmarks.common import LR_STEP_SHARE
from pipeline.benchmarks.learning_report import (
    HEADER,
    Scored,
    acceptance,
    flat_depth_verdict,
    learning_json,
    plot_curves,
    row,
    write_json,
)
from pipeline.benchmarks.learning_runs import (
    EXPERIMENTS,
    MAIN_CONFIG,
    Arm,
    ArmRun,
    lr_schedule_text,
    resolved,
    reuse_arm,
    slug,
    train_arm,
)
from pipeline.benchmarks.learning_scores import score_baselines, score_checkpoint

REPO = Path(__file__).resolve().parents[2]
CURVES_PNG = REPO / "docs" / "learning_curves.png"
RESULTS_JSON = REPO / "docs" / "learning.json"
MAIN = "two-stream + patches (paper)"
ABLATION = {
    "two-stream, no patches": "arm-no-patches.toml",
    "RGB-only + patches": "arm-rgb-only.toml",
    "RGB-only, no patches": "arm-rgb-only-no-patches.toml",
}
SWEEP = {
    "patches 10-20 %": "sweep-coverage-10-20.toml",
    "patches 40-60 %": "sweep-coverage-40-60.toml",
    "patches 60-80 %": "sweep-coverage-60-80.toml",
    "patches 40-60 px sides": "sweep-sides-40-60.toml",
    "patches 120-140 px sides": "sweep-sides-120-140.toml",
}
SNIPPET_STRIDES = (1, 2)
MAIN_STEPS = 8000


def make_data(root: Path, quick: bool, train_worlds: int, size: tuple[int, int]
              ) -> dict[str, object]:  # fmt: skip
    """Render the three sets at ``size`` (width, height) and ingest the training worlds (last
    world: the val split)."""
    frames = 40 if quick else None
    at = {"width": size[0], "height": size[1]}
    train = worlds.write_train(root / "train_src", 4 if quick else train_worlds,
                               frames or worlds.TRAIN_FRAMES, **at)  # fmt: skip
    val = worlds.write_val(root / "val_src", frames or worlds.VAL_FRAMES, **at)
    test = worlds.write_test(root / "test_src", frames, **at)
    options = IngestOptions(
        max_samples_per_shard=32,
        val_fraction=0.0,
        val_sessions=(train.names[-1],),
        snippet_strides=SNIPPET_STRIDES,
    )
    ingest_sequential("kitti-odometry", train.root, str(root / "shards"), options)
    return {"shards": root / "shards", "val": val, "test": test}


def arms_to_run(seeds: tuple[int, ...], arm_steps: int, sweep_steps: int,
                overrides: tuple[str, ...], lr_step_share: float
                ) -> list[tuple[Arm, int, int, bool]]:  # fmt: skip
    """(arm, seed, steps or 0 for the main budget, main?) for every run of the invocation."""
    share = {"lr_step_share": lr_step_share}
    runs = [(Arm(MAIN, (MAIN_CONFIG,), (*overrides, f"seed={seed}"), **share), seed, 0, True)
            for seed in seeds]  # fmt: skip
    first = seeds[0]
    for table, budget in ((ABLATION, arm_steps), (SWEEP, sweep_steps)):
        if budget > 0:
            runs += [(Arm(name, (MAIN_CONFIG, EXPERIMENTS / file), (*overrides, f"seed={first}"),
                          **share), first, budget, False)
                     for name, file in table.items()]  # fmt: skip
    return runs


def input_size(arms: list[Arm]) -> tuple[int, int]:
    """The (width, height) every arm trains at, which the worlds are rendered at; arms that
    disagree are an error (they share the worlds)."""
    sizes = {(cfg.data.width, cfg.data.height) for cfg in map(resolved, arms)}
    if len(sizes) != 1:
        raise ValueError(f"the arms train at different input sizes {sorted(sizes)}; they "
                         "share one set of worlds")  # fmt: skip
    return sizes.pop()


def benchmark_learning(
    quick: bool,
    steps: int | None,
    arm_steps: int | None,
    sweep_steps: int = 0,
    *,
    train_worlds: int | None = None,
    overrides: tuple[str, ...] = (),
    main_runs: dict[int | None, str] | None = None,
    reuse: dict[str, str] | None = None,
    seeds: tuple[int, ...] = (),
    command: str = "",
    code: str = "",
    write: bool = True,
    lr_step_share: float = LR_STEP_SHARE,
) -> str:
    """Train, score and tabulate; returns the Markdown section (and writes the JSON and the
    figure). ``main_runs`` (seed -> mlflow run id) and ``reuse`` (arm name -> run id) score
    earlier runs instead of training them again; a reused run must have been trained with
    the configuration this invocation would train it with. ``write`` False (``--no-write``)
    leaves ``docs/`` alone: the figure and the JSON go to the mlflow summary run only.
    ``lr_step_share``: the learning rate steps every this share of each run (by
    ``optim.lr_gamma``)."""
    if not 0 < lr_step_share <= 1:
        raise ValueError(f"lr_step_share must be in (0, 1], got {lr_step_share}")
    seeds = seeds or (1,)
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds repeat: {list(seeds)}")
    reuse, main_runs = dict(reuse or {}), dict(main_runs or {})
    unknown = set(reuse) - set(ABLATION) - set(SWEEP)
    if unknown:
        raise ValueError(f"no arm named {sorted(unknown)}; arms: {[*ABLATION, *SWEEP]}")
    if set(main_runs) - set(seeds) - {None}:
        raise ValueError(f"--main-run for seeds not in --seeds {list(seeds)}: {sorted(main_runs)}")
    if None in main_runs:  # one RUN_ID without a seed: the first seed's
        main_runs[seeds[0]] = main_runs.pop(None)
    main_steps = steps or (60 if quick else MAIN_STEPS)
    arm_steps = (40 if quick else 3000) if arm_steps is None else arm_steps
    planned = arms_to_run(seeds, arm_steps, sweep_steps, overrides, lr_step_share)
    size = input_size([arm for arm, *_ in planned])
    uri = tracking.resolve_tracking_uri(None)
    tracking.init_store(uri)
    started = time.monotonic()
    scored: list[Scored] = []
    with tempfile.TemporaryDirectory(prefix="bench_learning_") as tmp:
        root = Path(tmp)
        data = make_data(root, quick, train_worlds or worlds.TRAIN_WORLDS, size)
        shards = data["shards"]
        for arm, seed, budget, main in planned:
            earlier = main_runs.get(seed) if main else reuse.get(arm.name)
            run: ArmRun = (
                reuse_arm(arm, earlier, shards, root, uri)
                if earlier
                else train_arm(arm, shards, budget or main_steps, root, uri)
            )
            print(f"  scoring {arm.name}, seed {seed}", file=sys.stderr, flush=True)
            scored.append(Scored(run, seed, main, score_checkpoint(run.checkpoint, data["test"]),
                                 score_checkpoint(run.checkpoint, data["val"])))  # fmt: skip
        baselines = score_baselines(data["test"])
        val_baselines = score_baselines(data["val"])
    minutes = (time.monotonic() - started) / 60
    table = report(scored, baselines, val_baselines, main_steps, minutes, quick, overrides,
                   lr_step_share)  # fmt: skip
    runs = list({s.run.run_id: s.run for s in scored}.values())
    with tempfile.TemporaryDirectory() as folder:
        results = RESULTS_JSON if write else Path(folder, RESULTS_JSON.name)
        curves = CURVES_PNG if write else Path(folder, CURVES_PNG.name)
        write_json(results, learning_json(command, code, scored, baselines))
        labels = {s.run.run_id: f"{s.run.name}, seed {s.seed} ({s.run.steps})" for s in scored}
        plot_curves(runs, uri, curves, labels)
        _log_summary(uri, table, runs, [results, curves])
    return table


def report(scored: list[Scored], baselines: dict, val_baselines: dict, main_steps: int,
           minutes: float, quick: bool, overrides: tuple[str, ...],
           lr_step_share: float) -> str:  # fmt: skip
    straight, val_straight = baselines["straight_ahead"], val_baselines["straight_ahead"]
    mains = [s for s in scored if s.main]
    cfg = resolved(Arm(MAIN, (MAIN_CONFIG,), overrides))
    lines = [
        f"Main arm: `infra/experiments/{MAIN_CONFIG.name}` on the `cpu` preset"
        + "".join(f", `--set {o}`" for o in overrides)
        + f" (learning rate {lr_schedule_text(cfg.optim.lr_gamma, lr_step_share)}), {main_steps}"
        f" steps per seed"
        f" ({', '.join(str(s.seed) for s in mains)}); 2 Ray Train workers, batch "
        f"{cfg.optim.batch_size}, {cfg.data.width}x{cfg.data.height}; training shards with "
        f"snippets at strides {', '.join(map(str, SNIPPET_STRIDES))}; {minutes:.0f} min in all"
        + (" (`--quick`: a plumbing check, not the proof)" if quick else "")
        + ". Test: 8 held-out worlds (KITTI paths 09, 10 and 06 from their start, 02 from frame "
        "3000; world seeds 12 and 13). Pose errors are ratios to the constant straight-ahead "
        "step on the same worlds, pooled (frame-weighted), with the smallest and largest "
        "per-world ratio in brackets; snippet ATE per the SfMLearner protocol, t_rel/r_rel "
        "after iterative snippet scaling. Static share: the step predicted for a frame paired "
        "with itself over the step for the true pair (0 for a net that compares its frames, 1 "
        "for one that reads the step off the first image); stride-2 ratio: the step predicted "
        "for frames two apart over that for consecutive ones (truth about 2).",
        "",
        "### Test worlds",
        "",
        *HEADER,
    ]
    for s in scored:
        label = f"**{s.run.name}**" if s.main else s.run.name
        label += " (stopped early)" if s.run.stopped else ""
        lines.append(row(label, str(s.seed), str(s.run.steps), f"{s.run.minutes:.0f}", s.test,
                         straight))  # fmt: skip
    for name, per_world in baselines.items():
        lines.append(row(f"baseline: {name.replace('_', ' ')}", "-", "-", "-", per_world,
                         straight))  # fmt: skip
    lines += [f"- {s.run.name}, seed {s.seed}: {s.run.stopped}; scored at its last checkpoint "
              f"(step {s.run.steps})" for s in scored if s.run.stopped]  # fmt: skip
    lines += ["", "### Validation worlds (for choosing settings)", "", *HEADER]
    for s in mains:
        lines.append(row(f"{s.run.name}", str(s.seed), str(s.run.steps), f"{s.run.minutes:.0f}",
                         s.val, val_straight))  # fmt: skip
    lines += ["", "### The main arm's bars", ""]
    for s in mains:
        lines.append(f"- seed {s.seed}: " + "; ".join(acceptance(s, straight)) + ".")
    lines += [
        flat_depth_verdict([s.run for s in scored], tracking.resolve_tracking_uri(None)),
        f"- Per-world results of every arm, and the baselines: `docs/{RESULTS_JSON.name}`; "
        f"learning curves (validation on a held-out training world, every tenth of each run): "
        f"`docs/{CURVES_PNG.name}` and mlflow experiment `learning-benchmark`.",
        "",
        f"![learning curves](docs/{CURVES_PNG.name})",
    ]
    return "\n".join(lines)


def _log_summary(uri: str, table: str, runs: list[ArmRun], files: list[Path]) -> None:
    """The tables, the figure and the JSON as one mlflow run beside the training runs."""
    tracker = tracking.Tracker(uri)
    tracker.start("learning-benchmark", run_name="summary", tags={"benchmark": "learning"})
    tracker.set_tags({f"run.{slug(r.name)}.{r.steps}": r.run_id for r in runs})
    with tempfile.TemporaryDirectory() as folder:
        Path(folder, "learning.md").write_text(table)
        for file in files:
            Path(folder, file.name).write_bytes(file.read_bytes())
        tracker.log_artifacts(folder)
    tracker.end()
