"""KITTI odometry ground truth shipped with the project, and reading it.

The synthetic world's camera paths (``ingest.synthetic.kitti_path``), the metric tests and
the documented ``jobs/evaluate.py`` example use real KITTI trajectories. They live here so
that a fresh clone needs nothing else: ``poses/NN.txt.xz`` (sequences 00-10, the official
ground truth) and ``example_metric/{09,10}.txt.xz`` (a published visual-odometry estimate with
the devkit's reference numbers in ``README.md``), and ``times_00.txt.xz`` (sequence 00's
timestamps). The files are byte-for-byte the originals,
xz-compressed (3.6 MB of text in 1.1 MB). Licence: CC BY-NC-SA 3.0, see ``README.md`` here.

A user with the real KITTI dataset points ``--kitti-poses`` (or ``$TWOSTREAM_KITTI_POSES``)
at its ``poses`` folder; plain ``NN.txt`` files are found the same way.
"""

from __future__ import annotations

import gzip
import lzma
from pathlib import Path

HERE = Path(__file__).resolve().parent
POSES_DIR = HERE / "poses"  # 00.txt.xz .. 10.txt.xz
EXAMPLE_ESTIMATE_DIR = HERE / "example_metric"  # 09.txt.xz, 10.txt.xz
TIMES_00 = HERE / "times_00.txt.xz"  # sequence 00's timestamps (s), one per frame
# How a text file may be stored, plain first: a real KITTI folder holds plain NN.txt.
TEXT_SUFFIXES = ("", ".xz", ".gz")


def find_text_file(folder: Path | str, name: str) -> Path:
    """``folder/name``, or its compressed copy when only that exists.

    Returns the plain path when neither exists, so that an error names what was expected.
    """
    for suffix in TEXT_SUFFIXES:
        candidate = Path(folder) / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return Path(folder) / name


def read_text(path: Path | str) -> str:
    """The text of a file, decompressed when its name ends in ``.xz`` or ``.gz``."""
    path = Path(path)
    if path.suffix == ".xz":
        return lzma.decompress(path.read_bytes()).decode()
    if path.suffix == ".gz":
        return gzip.decompress(path.read_bytes()).decode()
    return path.read_text()


def pose_file(sequence: str) -> Path:
    """The shipped ground truth of a two-digit sequence ``"00".."10"``."""
    return find_text_file(POSES_DIR, f"{sequence}.txt")


def example_estimate_file(sequence: str) -> Path:
    """The shipped example estimate of ``"09"`` or ``"10"``."""
    return find_text_file(EXAMPLE_ESTIMATE_DIR, f"{sequence}.txt")
