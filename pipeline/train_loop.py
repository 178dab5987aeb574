"""The one training loop, for pre-train and fine-tune: Ray Train workers with DDP.

``fit(cfg, job)`` runs ``train_loop_per_worker`` on ``job.workers`` Ray Train workers
(gloo on CPU, NCCL on GPU, chosen by Ray from ``use_gpu``). Each worker reads its disjoint
share of the shards for exactly ``steps_per_epoch`` steps per epoch (``pipeline.dataset``),
so every rank calls ``ray.train.report`` on the same schedule (docs/ecosystem.md #4), and rank 0
alone attaches checkpoints. A stable run name under a fixed storage path makes a resubmitted
job resume from its last checkpoint (docs/ecosystem.md #2); ``FailureConfig`` restarts killed
workers from it. ``train_step`` is the optimisation step, testable without Ray. This is the
only module that imports ``ray.train``.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import ray.train
import ray.train.torch
import torch

from models.sfm import SfMModel
from pipeline.averaging import WeightAverage
from pipeline.batch import batch_to
from pipeline.build import build_optimizer, build_scheduler, build_sfm_model
from pipeline.checkpoint import (
    TrainState,
    load_checkpoint,
    load_weights,
    restore,
    restore_average,
    save_checkpoint,
)
from pipeline.config import TrainConfig, config_from_dict, to_dict
from pipeline.dataset import (
    batches_per_epoch,
    has_split,
    make_train_loader,
    make_val_loader,
    shard_urls,
)
from pipeline.metric_names import logged_metrics
from pipeline.progress import start_board
from pipeline.runtime import tune_cpu_runtime
from pipeline.tracking import NullTracker, Tracker
from pipeline.train_step import (
    DDP_OPTIONS,
    CollapseWatch,
    TrainingCollapsedError,
    learning_rates,
    set_grad_allreduce,
    train_step,
)
from pipeline.validation import sample_panel, validate

# A collective that never completes fails after this long instead of Ray's 30 minutes
# (docs/ecosystem.md #8).
COLLECTIVE_TIMEOUT_S = 300


@dataclasses.dataclass(frozen=True)
class JobSpec:
    """How and where one training job runs (everything outside the model's config)."""

    shards: str  # ingest output folder (summary.json + shards)
    storage: str  # absolute Ray Train storage path: checkpoints live in storage/run_name
    run_name: str  # stable: the same name resumes
    workers: int = 1
    gpus_per_worker: float = 0.0
    cpus_per_worker: float = 1.0
    loader_workers: int = 1
    max_steps: int = 0  # 0: the config's full schedule (epochs x steps per epoch)
    max_failures: int = 2  # worker restarts from the last checkpoint
    init_from: str = ""  # checkpoint directory to take the weights from (fine-tune)
    tracking_uri: str = ""  # mlflow store rank 0 logs to ("" = no tracking)
    mlflow_run_id: str = ""  # the run the driver created for this job


def _train_steps(cfg: TrainConfig, job: JobSpec, steps_per_epoch: int) -> int:
    full = cfg.optim.epochs * steps_per_epoch
    return min(full, job.max_steps) if job.max_steps > 0 else full


def validation_available(cfg: TrainConfig, shards: str) -> bool:
    """Whether the loop will validate: enabled in the config and a 'val' split exists."""
    return cfg.schedule.validate and has_split(shards, "val")


class _Window:
    """Mean step and data-wait times since the last log line."""

    def __init__(self) -> None:
        self.steps, self.step_s, self.wait_s = 0, 0.0, 0.0

    def add(self, step_s: float, wait_s: float) -> None:
        self.steps, self.step_s, self.wait_s = (
            self.steps + 1,
            self.step_s + step_s,
            self.wait_s + wait_s,
        )

    def drain(self, batch_size: int) -> dict[str, float]:
        if not self.steps:
            return {}
        mean_step = self.step_s / self.steps
        metrics = {
            "step_time_s": mean_step,
            "data_wait_s": self.wait_s / self.steps,
            "samples_per_s": batch_size / mean_step,
        }
        self.__init__()
        return metrics


def train_loop_per_worker(config: dict[str, Any]) -> None:
    """Ray Train worker body: build, restore or initialise, then train to the step budget.

    Rank 0 is the only mlflow writer (loss terms, learning rates, timings every
    ``schedule.log_every`` steps, a sample panel every ``image_every``, validation at every
    checkpoint); ``Tracker`` skips steps the run already has, so a restart after a failure
    never logs a step twice (docs/ecosystem.md #3). Every rank posts its step to the progress board.
    With ``optim.weight_average_decay`` > 0 rank 0 also keeps the weight average
    (``pipeline.averaging``, ~4 ms a step on the ``cpu`` preset): validation scores it, and
    checkpoints carry it. The sample panels show the trained weights, which are the ones
    whose warps the loss sees.
    """
    cfg = config_from_dict(config["cfg"])
    job = JobSpec(**config["job"])
    board = config.get("board")
    tune_cpu_runtime()
    context = ray.train.get_context()
    rank, world = context.get_world_rank(), context.get_world_size()
    if cfg.optim.batch_size % world:
        raise ValueError(
            f"optim.batch_size {cfg.optim.batch_size} does not split over {world} workers"
        )
    per_rank = cfg.optim.batch_size // world
    torch.manual_seed(cfg.seed + rank)
    device = ray.train.torch.get_device()

    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    urls, num_samples = shard_urls(job.shards, "train")
    steps_per_epoch = batches_per_epoch(num_samples, world_size=world, batch_size=per_rank)
    scheduler = build_scheduler(cfg, optimizer, steps_per_epoch)
    state = TrainState()
    checkpoint = ray.train.get_checkpoint()
    saved = None
    if checkpoint is not None:  # a retry after a failure, or a resubmitted job
        with checkpoint.as_directory() as directory:
            saved = load_checkpoint(directory)
        state = restore(saved, model=model, optimizer=optimizer, scheduler=scheduler)
    elif job.init_from:
        load_weights(model, load_checkpoint(job.init_from))
    ddp = ray.train.torch.prepare_model(model, parallel_strategy_kwargs=DDP_OPTIONS)
    set_grad_allreduce(ddp, cfg.optim.grad_allreduce)
    # Rank 0 alone validates and checkpoints, so it alone keeps the average (built after
    # prepare_model, which moved the model to its device).
    average = None
    if rank == 0 and cfg.optim.weight_average_decay > 0:
        average = WeightAverage(model, cfg.optim.weight_average_decay)
        if saved is not None:
            restore_average(saved, average)
    deployed = average.model if average is not None else model

    total = _train_steps(cfg, job, steps_per_epoch)
    if board is not None:
        board.join.remote(rank, os.getpid(), state.step, total)
    tracker: Tracker | NullTracker = NullTracker()
    val_urls: list[str] = []
    if rank == 0:
        if job.tracking_uri and job.mlflow_run_id:
            tracker = Tracker(job.tracking_uri)
            tracker.resume(job.mlflow_run_id)
            # CPU, memory, disk, network (GPU with nvml) of rank 0's node, under system/.
            tracker.start_system_metrics(node=None if world == 1 else "rank0")
            # What a worker really got: oversubscribed threads are a common silent slowdown.
            tracker.set_tags(
                {
                    "worker.device": str(device),
                    "worker.torch_threads": torch.get_num_threads(),
                    "worker.world_size": world,
                }
            )
        if validation_available(cfg, job.shards):
            val_urls = shard_urls(job.shards, "val")[0]
    loader = make_train_loader(
        urls,
        rank=rank,
        world_size=world,
        batch_size=per_rank,
        num_batches=steps_per_epoch,
        height=cfg.data.height,
        width=cfg.data.width,
        num_workers=job.loader_workers,
        seed=cfg.seed + state.step,
    )
    generator = torch.Generator(device=device).manual_seed(cfg.seed * 7919 + rank + state.step)
    schedule, batch_size = cfg.schedule, cfg.optim.batch_size
    window = _Window()
    watch = CollapseWatch(cfg.optim.collapse_patience)
    terms: dict[str, float] = {}
    while state.step < total:
        epoch_start = waited_since = time.perf_counter()
        for batch in loader:
            started = time.perf_counter()
            batch = batch_to(batch, device)
            terms = train_step(
                ddp, optimizer, batch, generator=generator, grad_clip_norm=cfg.optim.grad_clip_norm
            )
            scheduler.step()
            if average is not None:
                average.update(model)
            try:
                watch.observe(state.step + 1, terms)
            except TrainingCollapsedError as error:
                if board is None:
                    raise
                # Raised, Ray Train would retry from the last checkpoint, where the same seeds
                # replay the same steps into the same collapse. Every rank stops here (under
                # DDP they all see the same all-reduced gradients) and the driver fails the job.
                ray.get(board.post_collapse.remote(rank, str(error)))
                tracker.stop_system_metrics()
                return
            finished = time.perf_counter()
            window.add(finished - waited_since, started - waited_since)
            state.step += 1
            state.samples_seen += cfg.optim.batch_size
            if state.step % steps_per_epoch == 0:
                state.epoch += 1
                epoch_time = {"epoch_time_s": finished - epoch_start, "epoch": state.epoch}
                tracker.log_metrics(logged_metrics(epoch_time), state.step)
                epoch_start = finished
            last = state.step == total
            if state.step % schedule.log_every == 0 or last:
                metrics = {**terms, **learning_rates(optimizer), **window.drain(batch_size)}
                fresh = tracker.log_metrics(logged_metrics(metrics), state.step)
                if board is not None:
                    board.post.remote(
                        rank, state.step, terms["loss"], metrics.get("samples_per_s"), last
                    )
                if fresh and state.step % schedule.image_every == 0:
                    tracker.log_image(sample_panel(model, batch), "samples", state.step)
            if state.step % schedule.checkpoint_every == 0 or last:
                validation = _validate(deployed, val_urls, cfg, device) if val_urls else {}
                tracker.log_metrics(logged_metrics(validation), state.step)
                if board is not None and validation:
                    board.post_validation.remote(validation)
                _report(
                    {**terms, **validation}, state, model, optimizer, scheduler, cfg, rank, average
                )
            if state.step >= total:
                break
            waited_since = time.perf_counter()
    tracker.stop_system_metrics()


def _validate(
    model: SfMModel, urls: list[str], cfg: TrainConfig, device: torch.device
) -> dict[str, float]:
    loader = make_val_loader(
        urls,
        batch_size=cfg.optim.batch_size,
        height=cfg.data.height,
        width=cfg.data.width,
        max_samples=cfg.schedule.val_max_samples,
    )
    return validate(model, loader, device)


def _report(
    terms: dict[str, float],
    state: TrainState,
    model: SfMModel,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    cfg: TrainConfig,
    rank: int,
    average: WeightAverage | None,
) -> None:
    """Every rank reports at the same steps; only rank 0 attaches the checkpoint.

    Ray scores checkpoints by rank 0's metrics (the validation lives there).
    """
    metrics = {**terms, "step": state.step, "epoch": state.epoch}
    if rank != 0:
        ray.train.report(metrics, checkpoint=None)
        return
    with tempfile.TemporaryDirectory() as directory:
        save_checkpoint(
            directory,
            model=model,
            optimizer=optimizer,
            scheduler=scheduler,
            state=state,
            cfg=cfg,
            average=average,
        )
        ray.train.report(metrics, checkpoint=ray.train.Checkpoint.from_directory(directory))


# Ray keeps the latest checkpoint in any case; with a score it also keeps the best one.
CHECKPOINT_SCORE = "val_loss"


def fit(cfg: TrainConfig, job: JobSpec, board: Any = None) -> ray.train.Result:
    """Run (or resume) a training job on the current Ray cluster.

    ``board`` is the ``pipeline.progress`` board actor the ranks post to (one is started if
    none is given).

    Raises:
        TrainingCollapsedError: a rank's ``CollapseWatch`` fired. The run is not retried
            (``job.max_failures`` is for crashed workers): the ranks stop at that step, and
            the last checkpoint stays where it was.
    """
    storage = Path(job.storage)
    if not storage.is_absolute():
        raise ValueError(f"storage path {job.storage} must be absolute (Ray jobs change CWD)")
    shard_urls(job.shards, "train")  # a missing or empty shard folder fails here, not in workers
    resources = {"CPU": job.cpus_per_worker}
    if job.gpus_per_worker > 0:
        resources["GPU"] = job.gpus_per_worker
    scored = validation_available(cfg, job.shards)
    # Before the trainer: its workers get the board through their config.
    board = board if board is not None else start_board()
    trainer = ray.train.torch.TorchTrainer(
        train_loop_per_worker,
        train_loop_config={"cfg": to_dict(cfg), "job": dataclasses.asdict(job), "board": board},
        scaling_config=ray.train.ScalingConfig(
            num_workers=job.workers,
            use_gpu=job.gpus_per_worker > 0,
            resources_per_worker=resources,
        ),
        torch_config=ray.train.torch.TorchConfig(timeout_s=COLLECTIVE_TIMEOUT_S),
        run_config=ray.train.RunConfig(
            name=job.run_name,
            storage_path=str(storage),
            failure_config=ray.train.FailureConfig(max_failures=job.max_failures),
            checkpoint_config=ray.train.CheckpointConfig(
                num_to_keep=1,
                checkpoint_score_attribute=CHECKPOINT_SCORE if scored else None,
                checkpoint_score_order="min",
            ),
        ),
    )
    result = trainer.fit()
    collapse = ray.get(board.snapshot.remote()).collapse
    if collapse is not None:
        last = result.checkpoint.path if result.checkpoint else None
        raise TrainingCollapsedError(collapse, last)
    return result
