"""The optimisation step, testable without Ray: ``train_step`` and its gradient norms (global,
per network, at each input stream's first layer), the half-precision DDP gradient all-reduce,
and ``CollapseWatch``, which stops a run that can no longer learn.

``pipeline.train_loop`` runs it on Ray Train workers (and re-exports what its callers import
from there).
"""

from __future__ import annotations

import math

import torch

from models.sfm import SfMModel
from pipeline.batch import Batch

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


class TrainingCollapsedError(RuntimeError):
    """The run can no longer learn: a non-finite loss, or no gradient at all for many steps.

    ``last_checkpoint``: the path of the run's last checkpoint before it stopped, where the
    caller knows it (``pipeline.train_loop.fit`` does), so that what was learned is not lost.
    """

    def __init__(self, message: str, last_checkpoint: str | None = None) -> None:
        super().__init__(message)
        self.last_checkpoint = last_checkpoint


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
