"""The one training loop, for pre-train and fine-tune: Ray Train workers with DDP.

``fit(cfg, job)`` runs ``train_loop_per_worker`` on ``job.workers`` Ray Train workers
(gloo on CPU, NCCL on GPU, chosen by Ray from ``use_gpu``). Each worker reads its disjoint
share of the shards for exactly ``steps_per_epoch`` steps per epoch (``pipeline.dataset``),
so every rank calls ``ray.train.report`` on the same schedule (ECOSYSTEM #4), and rank 0 alone
attaches checkpoints. A stable run name under a fixed storage path makes a resubmitted job
resume from its last checkpoint (ECOSYSTEM #2); ``FailureConfig`` restarts killed workers from
it. ``train_step`` is the optimisation step, testable without Ray. This is the only module that
imports ``ray.train``.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import ray.train
import ray.train.torch
import torch

from models.sfm import SfMModel
from pipeline.batch import Batch, batch_to
from pipeline.build import build_optimizer, build_scheduler, build_sfm_model
from pipeline.checkpoint import TrainState, load_checkpoint, load_weights, restore, save_checkpoint
from pipeline.config import TrainConfig, config_from_dict, to_dict
from pipeline.dataset import batches_per_epoch, make_train_loader, shard_urls
from pipeline.runtime import tune_cpu_runtime

# A collective that never completes fails after this long instead of Ray's 30 minutes
# (ECOSYSTEM #8).
COLLECTIVE_TIMEOUT_S = 300
CHECKPOINTS_TO_KEEP = 2


def train_step(
    model: SfMModel | torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    *,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """Forward, backward and one optimiser step on ``batch``.

    ``model`` is an ``SfMModel`` or a DDP wrapper of one. ``generator`` must live on the
    batch's device: it drives augmentation and the auto-mask tie-break.

    Returns:
        The loss terms as floats, keyed ``loss``, ``photometric``, ``smoothness``,
        ``automask_fraction``.
    """
    model.train()
    out = model(batch["rgb_tgt"], batch["rgb_ctx"], batch["K"], generator=generator)
    optimizer.zero_grad(set_to_none=True)
    out.loss.total.backward()
    optimizer.step()
    terms = out.loss._asdict()
    terms["loss"] = terms.pop("total")
    return {name: float(value.detach()) for name, value in terms.items()}


@dataclasses.dataclass(frozen=True)
class JobSpec:
    """How and where one training job runs (everything outside the model's config)."""

    shards: str  # ingest output folder (summary.json + shards)
    storage: str  # absolute Ray Train storage path: checkpoints live in storage/run_name
    run_name: str  # stable: the same name resumes
    workers: int = 1
    gpus_per_worker: float = 0.0
    loader_workers: int = 1
    max_steps: int = 0  # 0: the config's full schedule (epochs x steps per epoch)
    checkpoint_every: int = 100  # steps; a checkpoint is also written at the end
    max_failures: int = 2  # worker restarts from the last checkpoint
    init_from: str = ""  # checkpoint directory to take the weights from (fine-tune)


def _train_steps(cfg: TrainConfig, job: JobSpec, steps_per_epoch: int) -> int:
    full = cfg.optim.epochs * steps_per_epoch
    return min(full, job.max_steps) if job.max_steps > 0 else full


def train_loop_per_worker(config: dict[str, Any]) -> None:
    """Ray Train worker body: build, restore or initialise, then train to the step budget."""
    cfg = config_from_dict(config["cfg"])
    job = JobSpec(**config["job"])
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
    scheduler = build_scheduler(cfg, optimizer)
    state = TrainState()
    checkpoint = ray.train.get_checkpoint()
    if checkpoint is not None:  # a retry after a failure, or a resubmitted job
        with checkpoint.as_directory() as directory:
            state = restore(
                load_checkpoint(directory), model=model, optimizer=optimizer, scheduler=scheduler
            )
    elif job.init_from:
        load_weights(model, load_checkpoint(job.init_from))
    ddp = ray.train.torch.prepare_model(model)

    urls, num_samples = shard_urls(job.shards, "train")
    steps_per_epoch = batches_per_epoch(num_samples, world_size=world, batch_size=per_rank)
    total = _train_steps(cfg, job, steps_per_epoch)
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
    terms: dict[str, float] = {}
    while state.step < total:
        for batch in loader:
            terms = train_step(ddp, optimizer, batch_to(batch, device), generator=generator)
            state.step += 1
            state.samples_seen += cfg.optim.batch_size
            if state.step % steps_per_epoch == 0:
                scheduler.step()
                state.epoch += 1
            if state.step % job.checkpoint_every == 0 or state.step == total:
                _report(terms, state, model, optimizer, scheduler, cfg, rank)
            if state.step >= total:
                break


def _report(
    terms: dict[str, float],
    state: TrainState,
    model: SfMModel,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    cfg: TrainConfig,
    rank: int,
) -> None:
    """Every rank reports at the same steps; only rank 0 attaches the checkpoint."""
    metrics = {**terms, "step": state.step, "epoch": state.epoch}
    if rank != 0:
        ray.train.report(metrics, checkpoint=None)
        return
    with tempfile.TemporaryDirectory() as directory:
        save_checkpoint(
            directory, model=model, optimizer=optimizer, scheduler=scheduler, state=state, cfg=cfg
        )
        ray.train.report(metrics, checkpoint=ray.train.Checkpoint.from_directory(directory))


def fit(cfg: TrainConfig, job: JobSpec) -> ray.train.Result:
    """Run (or resume) a training job on the current Ray cluster."""
    storage = Path(job.storage)
    if not storage.is_absolute():
        raise ValueError(f"storage path {job.storage} must be absolute (Ray jobs change CWD)")
    shard_urls(job.shards, "train")  # a missing or empty shard folder fails here, not in workers
    trainer = ray.train.torch.TorchTrainer(
        train_loop_per_worker,
        train_loop_config={"cfg": to_dict(cfg), "job": dataclasses.asdict(job)},
        scaling_config=ray.train.ScalingConfig(
            num_workers=job.workers,
            use_gpu=job.gpus_per_worker > 0,
            resources_per_worker={"CPU": 1, "GPU": job.gpus_per_worker}
            if job.gpus_per_worker > 0
            else {"CPU": 1},
        ),
        torch_config=ray.train.torch.TorchConfig(timeout_s=COLLECTIVE_TIMEOUT_S),
        run_config=ray.train.RunConfig(
            name=job.run_name,
            storage_path=str(storage),
            failure_config=ray.train.FailureConfig(max_failures=job.max_failures),
            checkpoint_config=ray.train.CheckpointConfig(num_to_keep=CHECKPOINTS_TO_KEEP),
        ),
    )
    return trainer.fit()
