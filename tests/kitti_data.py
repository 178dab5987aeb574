"""Where the shared KITTI odometry data lives: ``<repo root>/../shared/data/kitti_odometry``.

CI clones the repository with ``shared/`` beside it and checks that this folder exists, so a
skip here is visible in CI's output rather than silent.
"""

from __future__ import annotations

from pathlib import Path

import pytest

KITTI_ODOMETRY_DIR = Path(__file__).resolve().parents[1].parent / "shared/data/kitti_odometry"


def require_kitti_odometry() -> Path:
    """The data folder, or a pytest skip that says where it was looked for."""
    if not (KITTI_ODOMETRY_DIR / "poses").is_dir():
        pytest.skip(
            f"shared KITTI odometry data not found at {KITTI_ODOMETRY_DIR} "
            "(expected ../shared/data/kitti_odometry beside the repository)"
        )
    return KITTI_ODOMETRY_DIR
