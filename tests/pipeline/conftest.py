"""Fixtures for pipeline tests: the shared KITTI odometry data (skips with a clear message)."""

from __future__ import annotations

from pathlib import Path

import pytest
from kitti_data import require_kitti_odometry


@pytest.fixture(scope="session")
def kitti_odometry() -> Path:
    """``../shared/data/kitti_odometry``: real GT poses 00-10 and ``example_metric``."""
    return require_kitti_odometry()
