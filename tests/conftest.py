"""Shared setup: loopback-only Ray, and every test starts from the same torch seed."""

from __future__ import annotations

import os

# Every Ray the tests start stays on 127.0.0.1. Ray reads this once, when first imported,
# and conftest is imported before any test module (ECOSYSTEM #20).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import pytest
import torch


@pytest.fixture(scope="module")
def local_ray():
    """An in-process local Ray on 2 CPUs for one test module, shut down after it."""
    import ray  # only the Ray tests pay for importing it

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)
