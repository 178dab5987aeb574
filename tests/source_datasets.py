"""What the source-adapter tests (``tests/ingest/test_sources_*.py``) share: the small synthetic
datasets they read, written in each real layout, the values expected of them, and readers.

Expected values come from outside the adapters: intrinsics by hand (KITTI's field of view at
any width, the principal point at the image centre, as in ``test_synth_layouts.py``), poses
from the synthetic sequence itself (``make_sequence(...).path.poses``), timestamps from the
layout's own conventions (file names, 10 Hz, 17 Hz) and images/depth via plain cv2 reads.
The datasets themselves are the fixtures ``datasets`` and ``sequences`` of
``tests/ingest/conftest.py``.
"""

from __future__ import annotations

import shutil
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np

from ingest.records import FrameRecord
from ingest.sources import list_sessions, read_session
from ingest.synthetic import SynthConfig

WIDTH, HEIGHT = 64, 48
NUM_SEQUENCES, NUM_FRAMES = 2, 5
FX = 718.856 / 1241.0 * WIDTH  # KITTI's horizontal field of view at this width
CX, CY = (WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0
K_EXPECTED = np.array([[FX, 0.0, CX], [0.0, FX, CY], [0.0, 0.0, 1.0]])
CONFIG = SynthConfig(
    num_sequences=NUM_SEQUENCES, num_frames=NUM_FRAMES, width=WIDTH, height=HEIGHT, seed=3
)
QUALITY = 95
# Mean absolute difference (8-bit levels) of a q95 JPEG from its PNG: about 2.7 here, and
# about 14 with the red and blue channels swapped (the blue sky), which this must catch.
MAX_JPEG_ERROR = 5.0
POSE_ATOL = 1e-9  # poses are written with 12 significant digits
FRAME_DT_S = 0.1  # synthetic frame rate, 10 Hz
CITYSCAPES_HZ = 17.0

# Synthetic layout -> source name, and the session names each must list.
LAYOUT = {
    "kitti-odometry": "kitti",
    "kitti-raw": "kitti-raw",
    "cityscapes": "cityscapes",
    "sessions": "sessions",
    "video": "video",
}
NAMES = {
    "kitti-odometry": ["00", "01"],
    "kitti-raw": ["2030_01_01_drive_0001_sync", "2030_01_01_drive_0002_sync"],
    "cityscapes": ["train_synthcity_000000_000000", "train_synthcity_000001_000000"],
    "sessions": ["session_0000", "session_0001"],
    "video": ["session_0000", "session_0001"],
}
ALL_SOURCES = sorted(LAYOUT)
PNG_SOURCES = ["kitti-odometry", "kitti-raw", "cityscapes"]
RAW_START_S = datetime(2030, 1, 1, 12, tzinfo=UTC).timestamp()  # the writer's first frame
SESSION_SPACING_S = 3600


def copy_of(datasets: dict[str, Path], source: str, tmp_path: Path) -> Path:
    """A private copy of a source's dataset, for tests that damage it."""
    return Path(shutil.copytree(datasets[source], tmp_path / source))


def read_all(source: str, root: Path) -> dict[str, list[FrameRecord]]:
    return {
        ref.name: list(read_session(ref, jpeg_quality=QUALITY))
        for ref in list_sessions(source, root)
    }


def first_session(source: str, root: Path) -> list[FrameRecord]:
    return list(read_session(list_sessions(source, root)[0], jpeg_quality=QUALITY))


def decode(jpeg: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return image


def session_frame_files(root: Path) -> list[Path]:
    return sorted((root / "session_0000" / "images").iterdir())
