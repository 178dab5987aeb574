"""The driver side of a training job: checks, mlflow run, Ray, progress, final model.

``jobs/pretrain.py`` and ``jobs/finetune.py`` are this module's ``main`` with a stage name.
Everything that can be wrong is checked here, before any Ray worker starts: the config, the
shard folder (missing, empty, another schema, too few shards for the workers, a batch that
does not split), the tracking store (an unreachable server fails in seconds), and whether
the cluster can place the workers. Then one mlflow run per job is created (or, for a
resubmitted job, found again through ``<storage>/<run name>/mlflow_run.json``), the workers
train (``pipeline.train_loop.fit``) while a progress line reports from the board, and the
driver logs the final checkpoints and the exported depth and pose networks as mlflow models.

The Ray run name is stable (the experiment plus a hash of the config, the dataset digest and
the initial weights): the same command resumes instead of starting over (docs/ecosystem.md #2), and
``--max-steps`` may grow between submissions.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import sys
import tempfile
import threading
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch

from ingest.schema import CONTEXT_OFFSETS
from pipeline import ray_cluster, tracking
from pipeline.build import build_sfm_model
from pipeline.checkpoint import (
    CHECKPOINT_FILE,
    checkpoint_config,
    code_version,
    load_checkpoint,
    load_weights,
)
from pipeline.config import TrainConfig, load_config, to_dict, to_flat_dict
from pipeline.dataset import batches_per_epoch, is_uri, read_summary, shard_urls
from pipeline.export import EXAMPLE_BATCH, DepthPredictor, PosePredictor
from pipeline.inference import (
    BEST,
    CHECKPOINT_ARTIFACTS,
    LAST,
    CheckpointSource,
    resolve_checkpoint,
)
from pipeline.job_output import RESULT_BEST, RESULT_CHECKPOINT, RESULT_RUN, RESULT_STOPPED
from pipeline.progress import ProgressPrinter, start_board
from pipeline.train_loop import (
    CHECKPOINT_SCORE,
    JobSpec,
    TrainingCollapsedError,
    fit,
    validation_available,
)

STAGES = ("pretrain", "finetune")
# Experiment names follow stage and data: pretrain-d1m, pretrain-cityscapes, finetune-kitti.
DATA_BY_SOURCE = {
    "sessions": "d1m",
    "cityscapes": "cityscapes",
    "kitti-odometry": "kitti",
    "kitti-raw": "kitti",
    "video": "video",
}
RUN_STATE_FILE = "mlflow_run.json"  # in <storage>/<run name>/: which mlflow run this job is
MODEL_DEPTH, MODEL_POSE = "depth", "pose"
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a process ended by Ctrl-C
HASH_CHARS = 10


class JobError(ValueError):
    """A problem with the job's inputs, reported without a traceback."""


# --- checks --------------------------------------------------------------------------------


def resolve_preset(preset: str, gpus_per_worker: float) -> str:
    if preset != "auto":
        return preset
    return "paper" if gpus_per_worker > 0 else "cpu"


def check_shards(shards: str, cfg: TrainConfig, workers: int) -> dict[str, Any]:
    """Ingest's summary of ``shards`` after checking it can feed this config on ``workers``.

    Raises:
        JobError: with what is wrong and what to do.
    """
    try:
        summary = read_summary(shards)
        urls, samples = shard_urls(shards, "train")
    except ValueError as error:
        raise JobError(str(error)) from None
    if tuple(cfg.data.context_offsets) != CONTEXT_OFFSETS:
        raise JobError(
            f"data.context_offsets {list(cfg.data.context_offsets)} needs samples with those "
            f"contexts; the shards in {shards} hold {list(CONTEXT_OFFSETS)}"
        )
    if cfg.optim.batch_size % workers:
        raise JobError(
            f"optim.batch_size {cfg.optim.batch_size} does not split over {workers} workers"
        )
    if len(urls) < workers:
        raise JobError(
            f"{shards} has {len(urls)} train shards, fewer than the {workers} workers (each "
            "rank reads its own shards); ingest with smaller --shard-samples"
        )
    try:
        batches_per_epoch(samples, world_size=workers, batch_size=cfg.optim.batch_size // workers)
    except ValueError as error:
        raise JobError(f"{shards}: {error}") from None
    return summary


def check_cluster(workers: int, cpus_per_worker: float, gpus_per_worker: float) -> None:
    """Raise ``JobError`` when the connected cluster cannot place the worker group at all.

    Compares with the cluster's total resources (an autoscaling cluster that could grow is
    not accounted for: set fewer workers or let the autoscaler add nodes first).
    """
    total = ray.cluster_resources()
    needs = {"CPU": workers * cpus_per_worker, "GPU": workers * gpus_per_worker}
    for resource, needed in needs.items():
        have = total.get(resource, 0.0)
        if needed > have:
            raise JobError(
                f"{workers} workers need {needed:g} {resource}s, the Ray cluster has {have:g}; "
                f"use fewer --workers or a smaller --{resource.lower()}s-per-worker"
            )


def stable_run_name(
    experiment: str, cfg: TrainConfig, digest: str, init_from: str, stage: str
) -> str:
    """``<experiment>-<hash>`` of everything that defines the result (not the step budget)."""
    identity = json.dumps(
        {"cfg": to_dict(cfg), "data": digest, "init": init_from, "stage": stage}, sort_keys=True
    )
    return f"{experiment}-{hashlib.sha256(identity.encode()).hexdigest()[:HASH_CHARS]}"


# --- initial weights -----------------------------------------------------------------------


def resolve_init_from(
    init_from: str, *, uri: str | None, download_to: Path
) -> CheckpointSource | None:
    """A checkpoint folder/file, or an mlflow run id whose ``checkpoint/last`` is fetched."""
    if not init_from:
        return None
    try:
        return resolve_checkpoint(init_from, uri=uri, download_to=download_to)
    except ValueError as error:
        raise JobError(f"--init-from {init_from}: {error}") from None


# --- mlflow run ----------------------------------------------------------------------------


def open_run(
    tracker: tracking.Tracker | tracking.NullTracker,
    uri: str | None,
    state_file: Path,
    *,
    experiment: str,
    run_name: str,
    tags: dict[str, str],
    params: dict[str, Any],
    dataset: tuple[str, str, str],
) -> tuple[str | None, bool]:
    """Resume the job's mlflow run if ``state_file`` names one in this store, else start one.

    Returns:
        The run id (None without tracking) and whether it was resumed.
    """
    if uri is None:
        return None, False
    if state_file.is_file():
        saved = json.loads(state_file.read_text())
        if saved.get("tracking_uri") == uri and tracking.run_exists(uri, saved["run_id"]):
            return tracker.resume(saved["run_id"]), True
    run_id = tracker.start(experiment, run_name=run_name, tags=tags)
    tracker.log_params(params)
    source, name, digest = dataset
    tracker.log_dataset(source, name=name, digest=digest, context="train")
    state_file.parent.mkdir(parents=True, exist_ok=True)
    state_file.write_text(json.dumps({"tracking_uri": uri, "run_id": run_id}))
    return run_id, False


def lineage_tags(run: dict[str, str], uri: str) -> dict[str, str]:
    """Tags of a fine-tune that started from ``run``, plus a dashboard note linking it."""
    link = f"#/experiments/{run['experiment_id']}/runs/{run['run_id']}"
    base = "" if uri.startswith("sqlite") else uri.rstrip("/") + "/"
    return {
        "init_from_run_id": run["run_id"],
        "init_from_experiment": run["experiment_name"],
        "init_from_run_name": run["run_name"],
        "mlflow.note.content": (
            f"Fine-tuned from [{run['experiment_name']} / {run['run_name']}]({base}{link})."
        ),
    }


def best_checkpoint(result: Any) -> Any:
    """The kept checkpoint of ``result`` with the lowest validation loss (None without any)."""
    return min(
        result.best_checkpoints,
        key=lambda pair: pair[1].get(CHECKPOINT_SCORE, float("inf")),
        default=(None, None),
    )[0]


def log_final(
    tracker: tracking.Tracker | tracking.NullTracker, result: Any, cfg: TrainConfig
) -> dict[str, str]:
    """Log the last and best checkpoints and the depth and pose models; returns their URIs."""
    logged: dict[str, str] = {}
    for label, checkpoint in ((LAST, result.checkpoint), (BEST, best_checkpoint(result))):
        if checkpoint is None or (label == BEST and checkpoint.path == result.checkpoint.path):
            continue
        with checkpoint.as_directory() as directory:
            tracker.log_artifact(
                Path(directory) / CHECKPOINT_FILE, f"{CHECKPOINT_ARTIFACTS}/{label}"
            )
    if result.checkpoint is None:
        return logged
    with result.checkpoint.as_directory() as directory:
        saved = load_checkpoint(directory)
    trained = checkpoint_config(saved)
    model = build_sfm_model(trained)
    load_weights(model, saved)
    model.eval()
    example = np.random.default_rng(0).random(
        (EXAMPLE_BATCH, 3, trained.data.height, trained.data.width), dtype=np.float32
    )
    requirements = [f"torch=={torch.__version__.split('+')[0]}", f"numpy=={np.__version__}"]
    logged[MODEL_DEPTH] = tracker.log_pytorch_model(
        DepthPredictor(model), MODEL_DEPTH, (example,), requirements
    )
    logged[MODEL_POSE] = tracker.log_pytorch_model(
        PosePredictor(model), MODEL_POSE, (example, example[:, :, :, ::-1].copy()), requirements
    )
    return logged


# --- the job -------------------------------------------------------------------------------


def _start_ray(worker_logs: bool) -> bool:
    """Connect to ``$RAY_ADDRESS`` or start an embedded local Ray; True if we started it."""
    try:
        return ray_cluster.connect(num_cpus=os.cpu_count(), log_to_driver=worker_logs)
    except ray_cluster.RayConnectionError as error:
        raise JobError(str(error)) from None


def say(message: str) -> None:
    """Progress and diagnostics: stderr. Results (run id, checkpoint) go to stdout."""
    print(message, file=sys.stderr, flush=True)


def format_config(cfg: TrainConfig) -> str:
    """One line per config section, ``key=value`` pairs (the full tree is logged as params)."""
    sections: dict[str, list[str]] = {}
    for key, value in to_flat_dict(cfg).items():
        section, _, name = key.partition(".")
        sections.setdefault(section if name else "", []).append(f"{name or key}={value}")
    return "\n".join(
        f"  {section or 'run'}: {' '.join(pairs)}" for section, pairs in sections.items()
    )


def run_job(stage: str, args: argparse.Namespace) -> int:
    """Run one pre-train or fine-tune job from parsed arguments; returns the exit code."""
    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}")
    preset = resolve_preset(args.preset, args.gpus_per_worker)
    try:
        cfg = load_config(preset, paths=args.config, overrides=args.overrides)
    except ValueError as error:
        raise JobError(str(error)) from None
    if args.workers < 1:
        raise JobError("--workers must be at least 1")
    # A Ray job's CWD is temporary: local paths become absolute; URIs stay as they are.
    shards = args.shards if is_uri(args.shards) else str(Path(args.shards).resolve())
    summary = check_shards(shards, cfg, args.workers)
    data = args.data or DATA_BY_SOURCE.get(summary.get("parameters", {}).get("source"), "data")
    experiment = args.experiment or f"{stage}-{data}"

    if args.register_model and args.no_mlflow:
        raise JobError("--register-model needs mlflow: drop --no-mlflow")
    uri = None
    if not args.no_mlflow:
        try:
            uri = tracking.resolve_tracking_uri(args.mlflow_uri)
            tracking.init_store(uri)  # before any worker: health check, one-time schema
        except (ValueError, tracking.TrackingStoreUnreachableError) as error:
            raise JobError(str(error)) from None
    storage = Path(args.storage).resolve()
    run_name = args.run_name or stable_run_name(
        experiment, cfg, summary["digest"], args.init_from, stage
    )
    run_dir = storage / run_name
    initial = resolve_init_from(args.init_from, uri=uri, download_to=run_dir / "init")
    validating = validation_available(cfg, shards)

    say(f"{stage}: resolved config (preset {preset}):\n{format_config(cfg)}")
    if cfg.schedule.validate and not validating:
        say(f"note: {shards} has no 'val' split, so there is no validation")

    tracker = tracking.Tracker(uri) if uri is not None else tracking.NullTracker()
    tags = {
        "stage": stage,
        "data": data,
        "preset": preset,
        "dataset_digest": summary["digest"],
        "shards": shards,
        "ray_run_name": run_name,
        "ray_storage": str(storage),
        "code_version": code_version(),
    }
    ingest_run = tracking.find_ingest_run(uri, summary["digest"]) if uri is not None else None
    if ingest_run is not None:  # the run that wrote these shards, when it is in this store
        tags["ingest_run_id"] = ingest_run
    if initial is not None:
        tags["init_from"] = initial.path
        if initial.run is not None and uri is not None:
            tags |= lineage_tags(initial.run, uri)
    params = {
        **to_flat_dict(cfg),
        "job.workers": args.workers,
        "job.gpus_per_worker": args.gpus_per_worker,
        "job.cpus_per_worker": args.cpus_per_worker,
        "job.loader_workers": args.loader_workers,
        "job.max_steps": args.max_steps,
        "job.shards": shards,
    }
    run_id, resumed = open_run(
        tracker,
        uri,
        run_dir / RUN_STATE_FILE,
        experiment=experiment,
        run_name=run_name,
        tags=tags,
        params=params,
        dataset=(shards, shards.rstrip("/").rsplit("/", 1)[-1], summary["digest"]),
    )
    if run_id is not None:
        _log_config_artifact(tracker, cfg)
        if initial is not None and initial.run is not None:
            tracking.set_run_tags(uri, initial.run["run_id"], {"finetuned_by": run_id})
        say(f"mlflow: {'resumed' if resumed else 'new'} run {run_id} in {experiment!r} ({uri})")
        say(f"dashboard: {tracking.dashboard_command(uri)}")

    started_ray = False
    try:
        stop_on_sigterm()
        started_ray = _start_ray(args.worker_logs)
        stop_on_sigterm()
        check_cluster(args.workers, args.cpus_per_worker, args.gpus_per_worker)
        job = JobSpec(
            shards=shards,
            storage=str(storage),
            run_name=run_name,
            workers=args.workers,
            gpus_per_worker=args.gpus_per_worker,
            cpus_per_worker=args.cpus_per_worker,
            loader_workers=args.loader_workers,
            max_steps=args.max_steps,
            max_failures=args.max_failures,
            init_from=initial.path if initial is not None else "",
            tracking_uri=uri or "",
            mlflow_run_id=run_id or "",
        )
        say(f"{stage}: {args.workers} workers, checkpoints in {run_dir}")
        board = start_board()
        printer = ProgressPrinter(board, cfg.optim.batch_size).start()
        try:
            result = interruptible(lambda: fit(cfg, job, board))
        finally:
            printer.stop()
        models = log_final(tracker, result, cfg)
        registered = (
            register_models(tracker, models, args.register_model, tags)
            if args.register_model and run_id is not None
            else {}
        )
    except JobError:
        tracker.end(tracking.RUN_FAILED)
        raise
    except TrainingCollapsedError as error:
        tracker.end(tracking.RUN_FAILED)
        say(f"{stage}: FAILED, training collapsed: {error}")
        say(
            f"{stage}: not retried, since a restart from the last checkpoint would replay the "
            f"same steps (mlflow run {run_id} marked failed)"
        )
        # What it learned up to its last checkpoint stays usable (scored, fine-tuned from).
        print(f"{RESULT_STOPPED}training collapsed: {error}")
        print(f"{RESULT_CHECKPOINT}{error.last_checkpoint or 'none'}")
        if run_id is not None:
            print(f"{RESULT_RUN}{run_id}", flush=True)
        return EXIT_FAILED
    except KeyboardInterrupt:
        tracker.end(tracking.RUN_KILLED)
        say(
            f"\n{stage}: interrupted; stopping the workers. The same command resumes from the "
            f"last checkpoint in {run_dir}"
            + (f" (mlflow run {run_id} marked killed)" if run_id is not None else "")
        )
        return EXIT_INTERRUPTED
    except Exception:
        tracker.end(tracking.RUN_FAILED)
        say(traceback.format_exc())
        say(f"{stage}: FAILED (mlflow run {run_id} marked failed)")
        return EXIT_FAILED
    finally:
        # Ends the embedded Ray, or disconnects from a cluster, which ends this driver's
        # controller and its workers with it.
        if started_ray or ray.is_initialized():
            ray.shutdown()
    tracker.end(tracking.RUN_FINISHED)
    metrics = result.metrics or {}
    print(
        f"{stage}: done at step {metrics.get('step')}; loss {metrics.get('loss', float('nan')):.4f}"
        + (f", val_loss {metrics['val_loss']:.4f}" if "val_loss" in metrics else "")
    )
    print(f"{RESULT_CHECKPOINT}{result.checkpoint.path if result.checkpoint else 'none'}")
    best = best_checkpoint(result)
    if best is not None:
        print(f"{RESULT_BEST}{best.path}")  # lowest validation loss
    if run_id is not None:
        described = [
            f"{kind} {models[kind]}"
            + (f" (registered as {registered[kind]})" if kind in registered else "")
            for kind in (MODEL_DEPTH, MODEL_POSE)
            if kind in models
        ]
        print(f"{RESULT_RUN}{run_id}; models: {', '.join(described)}")
        print(f"dashboard: {tracking.dashboard_command(uri)}", flush=True)
    return 0


def stop_on_sigterm() -> None:
    """Let SIGTERM stop the job as Ctrl-C does (a clean stop, its mlflow run marked killed).

    ``kill PID`` and ``ray job stop`` (SIGTERM, then SIGKILL a few seconds later) would
    otherwise end the process without a word and leave its mlflow run RUNNING. Installed
    again once Ray has started: ``ray.init`` puts its own handler in place, which dies.
    """

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)


def interruptible(fn: Callable[[], Any]) -> Any:
    """``fn()`` in a worker thread, while this (main) thread waits for it and takes Ctrl-C.

    Ray Train handles SIGINT itself when ``fit`` runs in the main thread: it asks the
    controller to abort and waits in the signal handler, which hangs while workers are still
    starting and takes three Ctrl-C to give up. From another thread it installs no handler,
    and a Ctrl-C here is a ``KeyboardInterrupt`` that the job turns into a clean stop.
    """
    outcome: dict[str, Any] = {}

    def target() -> None:
        try:
            outcome["value"] = fn()
        except BaseException as error:  # handed to the main thread as is
            outcome["error"] = error

    thread = threading.Thread(target=target, name="fit", daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(timeout=0.5)
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


def register_models(
    tracker: tracking.Tracker | tracking.NullTracker,
    models: dict[str, str],
    name: str,
    tags: dict[str, Any],
) -> dict[str, str]:
    """Register each logged model (depth, pose) as ``<name>-<kind>`` with the run's lineage
    tags (stage, data digest, shards, code version, what it started from) and its run id;
    returns ``"<name>-<kind> v<version>"`` by kind."""
    lineage = {key: value for key, value in tags.items() if not key.startswith("mlflow.")}
    registered = {}
    for kind, model_uri in models.items():
        version = tracker.register_model(
            model_uri, f"{name}-{kind}", {**lineage, "run_id": tracker.run_id, "model": kind}
        )
        registered[kind] = f"{name}-{kind} v{version}"
    return registered


def _log_config_artifact(
    tracker: tracking.Tracker | tracking.NullTracker, cfg: TrainConfig
) -> None:
    with tempfile.TemporaryDirectory(prefix="config-") as folder:
        path = Path(folder) / "config.json"
        path.write_text(json.dumps(to_dict(cfg), indent=2))
        tracker.log_artifact(path)
