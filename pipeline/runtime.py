"""Process-level tuning for CPU training: ``tune_cpu_runtime()`` once per process.

Denormal floats (magnitudes below ~1e-38) take a slow microcode path on x86. Early in
training, Adam's second moments and the gradients of flat image regions (sky) fall into that
range, and whole steps slowed down 10-50x on the synthetic sequences; flushing them to zero
changes nothing measurable in the optimisation and removes the stall.

glibc's default allocator serves each large tensor (anything over its dynamic mmap
threshold) with a fresh ``mmap`` and returns it to the kernel on free, so every training step
page-faults and zero-fills gigabytes of activations again. Keeping freed memory in the heap
halves the cost of the memory-bound parts of the step (warp, SSIM, loss) on the 2-core
machine; BENCHMARKS.md (model section) measures it side by side. It is the same effect
PyTorch's CPU performance guide gets from jemalloc or tcmalloc, without a dependency.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

import torch

logger = logging.getLogger(__name__)

# mallopt parameter numbers from glibc's <malloc.h>.
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# glibc refuses mmap thresholds above half its heap size (HEAP_MAX_SIZE = 64 MiB on 64-bit).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
# Keep up to this much freed memory in the heap instead of returning it to the kernel.
TRIM_THRESHOLD_BYTES = 2**31 - 1  # mallopt takes a C int


def tune_cpu_allocator() -> bool:
    """Make glibc keep large freed blocks for reuse; returns False where it cannot."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl, macOS)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
    ok = bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)) and ok
    if not ok:
        logger.warning("mallopt refused the allocator settings; CPU steps will be slower")
    return ok


def tune_cpu_runtime() -> dict[str, bool]:
    """Apply every CPU-side tuning of this module; returns which ones took effect."""
    return {"allocator": tune_cpu_allocator(), "flush_denormal": torch.set_flush_denormal(True)}
