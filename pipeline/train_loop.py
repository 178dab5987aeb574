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
import math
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
from pipeline.batch import Batch, batch_to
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
from pipeline.progress import start_board
from pipeline.runtime import tune_cpu_runtime
from pipeline.tracking import NullTracker, Tracker
from pipeline.validation import sample_panel, validate

# A collective that never completes fails after this long instead of Ray's 30 minutes
# (docs/ecosystem.md #8).
COLLECTIVE_TIMEOUT_S = 300
# Gradients live in DDP's communication buckets (no copy in and out per step), and the graph
# is the same every step (static), which lets DDP skip its per-step unused-parameter search.
DDP_OPTIONS = {"gradient_as_bucket_view": True, "static_graph": True}
# ``optim.grad_allreduce``: the dtype gradients travel in. bf16 keeps fp32's exponent range
# (fp16 flushes gradients below 6e-8 to zero, and photometric gradients get that small).
GRAD_ALLREDUCE_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}
# The SfMModel's two networks, by attribute name: each gets its own gradient norm.
NETWORKS = ("depth_net", "pose_net")


def _half_allreduce_hook(dtype: torch.dtype):
    """A DDP comm hook: each bucket cast to ``dtype``, divided by the world size, summed over
    ranks and cast back into the fp32 bucket. (torch's own bf16 hook refuses gloo.)"""

    # No return annotation: DDP compares it with the class itself, and this module's
    # ``from __future__ import annotations`` would turn it into a string.
    def hook(process_group, bucket):  # -> torch.futures.Future[torch.Tensor]
        group = process_group if process_group is not None else torch.distributed.group.WORLD
        buffer = bucket.buffer()
        compressed = buffer.to(dtype).div_(group.size())
        summed = torch.distributed.all_reduce(compressed, group=group, async_op=True)

        def decompress(future: torch.futures.Future) -> torch.Tensor:
            return buffer.copy_(future.value()[0])

        return summed.get_future().then(decompress)

    return hook


def set_grad_allreduce(model: torch.nn.Module, dtype_name: str) -> bool:
    """Make a DDP ``model`` all-reduce its gradients in ``dtype_name`` ("fp32": as they are).

    Half the bytes per all-reduce; the optimiser still steps on fp32 gradients (cast back
    after the sum). Returns whether a hook was registered (never for an unwrapped model: one
    worker has nothing to all-reduce).
    """
    dtype = GRAD_ALLREDUCE_DTYPES.get(dtype_name)
    if dtype is None or not isinstance(model, torch.nn.parallel.DistributedDataParallel):
        return False
    model.register_comm_hook(state=None, hook=_half_allreduce_hook(dtype))
    return True


def train_step(
    model: SfMModel | torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    *,
    generator: torch.Generator | None = None,
    grad_clip_norm: float = 0.0,
) -> dict[str, float]:
    """Forward, backward and one optimiser step on ``batch``.

    ``model`` is an ``SfMModel`` or a DDP wrapper of one. ``generator`` must live on the
    batch's device: it drives augmentation and the auto-mask tie-break. ``grad_clip_norm`` > 0
    rescales the gradients of both networks together so their global L2 norm is at most that;
    under DDP the gradients are already averaged over ranks here, so every rank clips alike.

    Returns:
        The loss terms as floats, keyed ``loss``, ``photometric``, ``smoothness``,
        ``automask_fraction``, and the gradient norms before clipping: ``grad_norm`` (global),
        ``grad_norm_depth_net`` / ``grad_norm_pose_net``, and at each input stream's first
        layer (``input_gradient_norms``; a dying run shows there first).
    """
    model.train()
    out = model(batch["rgb_tgt"], batch["rgb_ctx"], batch["K"], generator=generator)
    optimizer.zero_grad(set_to_none=True)
    out.loss.total.backward()
    sfm = getattr(model, "module", model)  # the SfMModel inside a DDP wrapper
    norms = {name: _grad_norm(getattr(sfm, name)) for name in NETWORKS}
    grad_norm = torch.linalg.vector_norm(torch.stack(list(norms.values())))
    # Taken before clipping, which scales but never zeroes them.
    input_norms = input_gradient_norms(sfm)
    if grad_clip_norm > 0:
        torch.nn.utils.clip_grads_with_norm_(sfm.parameters(), grad_clip_norm, grad_norm)
    optimizer.step()
    terms = {name: value for name, value in out.loss._asdict().items() if value is not None}
    terms["loss"] = terms.pop("total")
    terms["grad_norm"] = grad_norm
    terms.update({f"grad_norm_{name}": norm for name, norm in norms.items()})
    terms.update(input_norms)
    return {name: float(value.detach()) for name, value in terms.items()}


def _grad_norm(module: torch.nn.Module) -> torch.Tensor:
    return torch.nn.utils.get_total_norm(
        [p.grad for p in module.parameters() if p.grad is not None]
    )


def input_gradient_norms(sfm: SfMModel) -> dict[str, torch.Tensor]:
    """Gradient norm at the first layer of every input stream, keyed
    ``grad_norm_<network>_<stream>_input`` (``input_layers()`` of each network).

    Exactly zero means that stream's output no longer depends on its input: a network whose
    whole gradient is zero shows it, and so does a pose tower with one layer of dead ReLUs,
    whose remaining biases still get gradient and so hide it from the network's norm.
    """
    return {
        input_gradient_key(name, stream): _grad_norm(layer)
        for name in NETWORKS
        for stream, layer in getattr(sfm, name).input_layers().items()
    }


_INPUT_SUFFIX = "_input"


def input_gradient_key(network: str, stream: str) -> str:
    """The terms key of one input stream's first-layer gradient norm."""
    return f"grad_norm_{network}_{stream}{_INPUT_SUFFIX}"


def split_input_gradient_key(key: str) -> tuple[str, str] | None:
    """``(network, stream)`` of an ``input_gradient_key``; None for any other key."""
    for network in NETWORKS:
        prefix = input_gradient_key(network, "").removesuffix(_INPUT_SUFFIX)
        stream = key.removeprefix(prefix).removesuffix(_INPUT_SUFFIX)
        if stream and key == input_gradient_key(network, stream):
            return network, stream
    return None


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


class TrainingCollapsedError(RuntimeError):
    """The run can no longer learn: a non-finite loss, or no gradient at all for many steps."""


class CollapseWatch:
    """Fail loudly instead of spending the rest of the budget on a run that cannot learn.

    A from-scratch run dies in three ways seen here, all while the loss still prints a
    plausible number: the pose net blows up until every warp leaves the image (no gradient
    anywhere); the depth net's sigmoid saturates (no gradient into the depth net); or a pose
    tower's ReLUs die: one layer is all zero for every sample, so the tower outputs a
    constant motion (its biases) whatever the images; at lr 2e-3 without normalisation
    this is where both towers of a 6000-step run ended, and its constant motion still scored
    near the straight-ahead baseline. Each shows as an exactly-zero gradient at that
    stream's first layer (``input_gradient_norms``), which is what is watched. Under DDP the
    gradients are all-reduced first, so every rank raises at the same step. ``patience`` 0
    turns the zero-gradient check off (non-finite values always raise). Under Ray Train the
    ranks then stop and ``fit`` raises, without a retry (see ``fit``).
    """

    def __init__(self, patience: int) -> None:
        self.patience = patience
        self.zero_steps: dict[str, int] = {}

    def observe(self, step: int, terms: dict[str, float]) -> None:
        loss, grad_norm = terms["loss"], terms["grad_norm"]
        if not (math.isfinite(loss) and math.isfinite(grad_norm)):
            raise TrainingCollapsedError(
                f"step {step}: loss {loss} and gradient norm {grad_norm} are not both finite; "
                "lower optim.lr_depth / optim.lr_pose or raise optim.warmup_steps"
            )
        for key, value in terms.items():
            stream_of = split_input_gradient_key(key)
            if stream_of is None:
                continue
            zero = value == 0.0
            self.zero_steps[key] = self.zero_steps.get(key, 0) + 1 if zero else 0
            if self.patience and self.zero_steps[key] >= self.patience:
                network, stream = stream_of
                raise TrainingCollapsedError(
                    f"step {step}: no gradient has reached the {network}'s {stream} input layer "
                    f"for {self.zero_steps[key]} steps: its output no longer depends on that "
                    "input, so it cannot learn any more (a layer of dead ReLUs, a saturated "
                    "depth sigmoid, or every warp out of the image: see the logged sample "
                    "panels). pose_net.group_norm=true keeps the pose towers' ReLUs alive; "
                    "lower optim.lr_depth / optim.lr_pose or raise optim.warmup_steps; "
                    "optim.collapse_patience=0 turns this check off"
                )


def learning_rates(optimizer: torch.optim.Optimizer) -> dict[str, float]:
    """``lr_depth_net`` and ``lr_pose_net``: ``pipeline.build.build_optimizer``'s two groups."""
    return {f"lr_{group['name']}": group["lr"] for group in optimizer.param_groups}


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
                return
            finished = time.perf_counter()
            window.add(finished - waited_since, started - waited_since)
            state.step += 1
            state.samples_seen += cfg.optim.batch_size
            if state.step % steps_per_epoch == 0:
                state.epoch += 1
                epoch_time = {"epoch_time_s": finished - epoch_start, "epoch": state.epoch}
                tracker.log_metrics(epoch_time, state.step)
                epoch_start = finished
            last = state.step == total
            if state.step % schedule.log_every == 0 or last:
                metrics = {**terms, **learning_rates(optimizer), **window.drain(batch_size)}
                fresh = tracker.log_metrics(metrics, state.step)
                if board is not None:
                    board.post.remote(
                        rank, state.step, terms["loss"], metrics.get("samples_per_s"), last
                    )
                if fresh and state.step % schedule.image_every == 0:
                    tracker.log_image(sample_panel(model, batch), "samples", state.step)
            if state.step % schedule.checkpoint_every == 0 or last:
                validation = _validate(deployed, val_urls, cfg, device) if val_urls else {}
                tracker.log_metrics(validation, state.step)
                if board is not None and validation:
                    board.post_validation.remote(validation)
                _report(
                    {**terms, **validation}, state, model, optimizer, scheduler, cfg, rank, average
                )
            if state.step >= total:
                break
            waited_since = time.perf_counter()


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
        raise TrainingCollapsedError(collapse)
    return result
