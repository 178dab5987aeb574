"""CPU runtime tuning takes effect on this machine kind (glibc, x86)."""

from __future__ import annotations

import torch

from pipeline.runtime import tune_cpu_runtime


def test_tune_cpu_runtime_flushes_denormals() -> None:
    applied = tune_cpu_runtime()
    try:
        assert applied == {"allocator": True, "flush_denormal": True}
        tiny = torch.tensor([1e-39], dtype=torch.float32)  # below float32's normal range
        assert float(tiny * 1.0) == 0.0
    finally:
        torch.set_flush_denormal(False)  # leave the test process as it was
