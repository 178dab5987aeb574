"""Shared setup: loopback-only Ray, one temp folder per session, the same torch seed per test."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest
import torch

# Every Ray the tests start stays on 127.0.0.1. Ray reads this once, when first imported,
# and conftest is imported before any test module (ECOSYSTEM #20).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

# One temp folder for the whole session, removed at its end: what the tests and every process
# they start leave in the temp dir (multiprocessing's pymp-* folders of killed loader workers,
# mlflow's db_init_lock files, in-process Ray's sessions, pytest's tmp_path) would otherwise
# pile up in /tmp. Short, because Ray's Unix socket paths under it must stay < 108 characters.
SESSION_TMP = tempfile.mkdtemp(prefix="tst-")
os.environ["TMPDIR"] = SESSION_TMP
tempfile.tempdir = None  # forget the cached /tmp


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
