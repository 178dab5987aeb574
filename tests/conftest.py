"""Shared setup: loopback-only Ray, one temp folder per session, the same torch seed per test."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest
import torch

# Every Ray the tests start stays on 127.0.0.1. Ray reads this once, when first imported,
# and conftest is imported before any test module (docs/ecosystem.md #20).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

# The processes the tests start (Ray's raylet and workers, job subprocesses and their
# loader processes) get one temp folder for the session, removed at its end: what they leave there
# (pymp-* folders of killed workers, Ray sessions and logs) would otherwise pile up in /tmp.
# This process keeps the system temp dir: multiprocessing removes its own pymp-* folder there
# at exit, after pytest_sessionfinish. Short, because Ray's Unix socket paths under it must
# stay below 108 characters.
tempfile.tempdir = tempfile.gettempdir()
SESSION_TMP = tempfile.mkdtemp(prefix="tst-")
os.environ["TMPDIR"] = SESSION_TMP


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    shutil.rmtree(SESSION_TMP, ignore_errors=True)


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
