"""``optim.grad_allreduce``: DDP gradients summed in bf16/fp16 over real gloo ranks."""

from __future__ import annotations

import multiprocessing
import queue

import pytest
import torch
from helpers import free_port, gloo_rank_gradients

from pipeline.config import load_config
from pipeline.train_loop import set_grad_allreduce

WORLD = 2
EXACT_MEAN = sum(1.0 + r + 1.0 / 3.0 for r in range(WORLD)) / WORLD  # 2.8333...


def gradients(allreduce: str) -> list[tuple[int, torch.Tensor, bool]]:
    context = multiprocessing.get_context("spawn")
    results = context.Queue()
    port = free_port()
    ranks = [
        context.Process(target=gloo_rank_gradients, args=(r, WORLD, port, allreduce, results))
        for r in range(WORLD)
    ]
    for process in ranks:
        process.start()
    gathered = []
    while len(gathered) < WORLD:  # fail fast when a rank dies instead of waiting on the queue
        try:
            gathered.append(results.get(timeout=1))
        except queue.Empty:
            dead = [p.exitcode for p in ranks if p.exitcode not in (None, 0)]
            assert not dead, f"a gloo rank failed (exit codes {dead})"
    for process in ranks:
        process.join(timeout=60)
        assert process.exitcode == 0
    return [(rank, torch.tensor(grad), hooked) for rank, grad, hooked in sorted(gathered)]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("allreduce", "dtype"), [("bf16", torch.bfloat16), ("fp16", torch.float16)]
)
def test_half_precision_allreduce_averages_in_that_dtype(allreduce: str, dtype) -> None:
    for _, grad, hooked in gradients(allreduce):
        assert hooked
        assert grad.dtype == torch.float32  # the optimiser still sees fp32
        # As the hook does it: each rank's gradient cast, halved and summed in the half dtype.
        shares = [torch.tensor(1.0 + r + 1.0 / 3.0).to(dtype) / WORLD for r in range(WORLD)]
        expected = (shares[0] + shares[1]).float()
        assert torch.allclose(grad, torch.full_like(grad, expected.item()), rtol=0, atol=1e-6)
        assert not torch.allclose(grad, torch.full_like(grad, EXACT_MEAN), rtol=0, atol=1e-4)


@pytest.mark.slow
def test_fp32_allreduce_is_ddp_unchanged() -> None:
    for _, grad, hooked in gradients("fp32"):
        assert not hooked
        assert torch.allclose(grad, torch.full_like(grad, EXACT_MEAN), rtol=0, atol=1e-6)


def test_an_unwrapped_model_gets_no_hook() -> None:
    assert not set_grad_allreduce(torch.nn.Linear(2, 1), "bf16")


def test_the_option_is_checked() -> None:
    assert (
        load_config("cpu", overrides=["optim.grad_allreduce=bf16"]).optim.grad_allreduce == "bf16"
    )
    with pytest.raises(ValueError, match="grad_allreduce"):
        load_config("cpu", overrides=["optim.grad_allreduce=int8"])
