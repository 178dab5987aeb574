"""Source adapters on damaged copies of the datasets: bad images, missing or invalid intrinsics,
unreadable videos and corrupt ground truth are rejected by name or are clear errors (datasets and
expected values: ``tests/source_datasets.py``)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from source_datasets import (
    ALL_SOURCES,
    HEIGHT,
    NUM_FRAMES,
    PNG_SOURCES,
    WIDTH,
    copy_of,
    first_session,
    session_frame_files,
)

from ingest.records import (
    REASON_BAD_INTRINSICS,
    REASON_EMPTY_FILE,
    REASON_NO_INTRINSICS,
    REASON_NOT_AN_IMAGE,
    REASON_TRUNCATED,
    REASON_UNREADABLE,
)
from ingest.sources import SourceError, list_sessions, read_session


def test_sessions_bad_jpegs_are_rejected_by_name(datasets: dict[str, Path], tmp_path: Path) -> None:
    root = copy_of(datasets, "sessions", tmp_path)
    files = session_frame_files(root)
    files[0].write_bytes(b"")
    files[1].write_text("this is not a JPEG\n")
    files[2].write_bytes(files[2].read_bytes()[: files[2].stat().st_size // 2])
    frames = first_session("sessions", root)
    assert [f.rejected for f in frames] == [
        REASON_EMPTY_FILE,
        REASON_NOT_AN_IMAGE,
        REASON_TRUNCATED,
        None,
        None,
    ]
    for frame, path in zip(frames[:3], files, strict=False):
        assert frame.jpeg is None and str(path) in frame.detail
        assert frame.timestamp_s == int(path.stem) / 10**9  # still placed in time


@pytest.mark.parametrize("source", PNG_SOURCES)
def test_png_sources_bad_images_are_rejected_by_name(
    source: str, datasets: dict[str, Path], tmp_path: Path
) -> None:
    root = copy_of(datasets, source, tmp_path)
    paths = [Path(f.source_path) for f in first_session(source, root)]
    paths[0].write_bytes(b"")
    paths[1].write_text("not a PNG\n")
    paths[2].write_bytes(paths[2].read_bytes()[: paths[2].stat().st_size // 2])
    frames = first_session(source, root)
    assert [f.rejected for f in frames] == [
        REASON_EMPTY_FILE,
        REASON_NOT_AN_IMAGE,
        REASON_TRUNCATED,
        None,
        None,
    ]
    assert all(str(p) in f.detail for f, p in zip(frames[:3], paths, strict=False))


def remove_intrinsics(source: str, root: Path) -> str:
    """Delete the intrinsics of session 0; returns the file the detail must name."""
    if source == "kitti-odometry":
        path = root / "sequences" / "00" / "calib.txt"
    elif source == "kitti-raw":
        path = root / "2030_01_01" / "calib_cam_to_cam.txt"
    elif source == "cityscapes":
        path = root / "camera" / "train" / "synthcity"
        for camera in path.glob("synthcity_000000_*_camera.json"):
            camera.unlink()
        return str(path)
    else:
        path = root / "session_0000" / "intrinsics.json"
    path.unlink()
    return str(path)


@pytest.mark.parametrize("source", ALL_SOURCES)
def test_missing_intrinsics_reject_every_frame(
    source: str, datasets: dict[str, Path], tmp_path: Path
) -> None:
    root = copy_of(datasets, source, tmp_path)
    named = remove_intrinsics(source, root)
    frames = first_session(source, root)
    assert len(frames) == NUM_FRAMES
    assert all(f.rejected == REASON_NO_INTRINSICS and f.jpeg is None for f in frames)
    assert all(named in f.detail for f in frames)


@pytest.mark.parametrize("source", ["sessions", "video"])
@pytest.mark.parametrize(
    ("change", "expect"),
    [
        ({"fx": -37.0}, "focal lengths must be positive"),
        ({"fy": float("nan")}, "non-finite"),
        ({"width": 128, "height": 96}, "is for 128x96"),
    ],
)
def test_invalid_intrinsics_json_rejects_every_frame(
    source: str, change: dict, expect: str, datasets: dict[str, Path], tmp_path: Path
) -> None:
    root = copy_of(datasets, source, tmp_path)
    path = root / "session_0000" / "intrinsics.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **change}))
    frames = first_session(source, root)
    assert len(frames) == NUM_FRAMES
    assert all(f.rejected == REASON_BAD_INTRINSICS for f in frames)
    assert all(str(path) in f.detail and expect in f.detail for f in frames)


@pytest.mark.parametrize("text", ["{not json", "[1, 2, 3]", '{"fx": "wide"}'])
def test_malformed_intrinsics_json_is_invalid(
    text: str, datasets: dict[str, Path], tmp_path: Path
) -> None:
    root = copy_of(datasets, "sessions", tmp_path)
    (root / "session_0000" / "intrinsics.json").write_text(text)
    assert {f.rejected for f in first_session("sessions", root)} == {REASON_BAD_INTRINSICS}


def test_kitti_calib_without_p2_is_invalid(datasets: dict[str, Path], tmp_path: Path) -> None:
    root = copy_of(datasets, "kitti-odometry", tmp_path)
    calib = root / "sequences" / "00" / "calib.txt"
    calib.write_text("".join(ln + "\n" for ln in calib.read_text().splitlines() if ln[:2] != "P2"))
    frames = first_session("kitti-odometry", root)
    assert {f.rejected for f in frames} == {REASON_BAD_INTRINSICS}
    assert "no P2 line" in frames[0].detail


def test_kitti_raw_rectified_size_must_match_the_images(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    root = copy_of(datasets, "kitti-raw", tmp_path)
    calib = root / "2030_01_01" / "calib_cam_to_cam.txt"
    lines = calib.read_text().splitlines()
    lines = ["S_rect_02: 1.242e+03 3.75e+02" if ln.startswith("S_rect_02") else ln for ln in lines]
    calib.write_text("\n".join(lines) + "\n")
    frames = first_session("kitti-raw", root)
    assert {f.rejected for f in frames} == {REASON_BAD_INTRINSICS}
    assert "is for 1242x375" in frames[0].detail


def test_unreadable_video_is_one_rejected_record(datasets: dict[str, Path], tmp_path: Path) -> None:
    root = copy_of(datasets, "video", tmp_path)
    video = root / "session_0000" / "video.mp4"
    video.write_bytes(np.random.default_rng(0).bytes(4096))
    frames = first_session("video", root)
    assert len(frames) == 1
    assert (frames[0].rejected, frames[0].index, frames[0].source_path) == (
        REASON_UNREADABLE,
        0,
        str(video),
    )
    assert str(video) in frames[0].detail


def test_video_shorter_than_its_ground_truth_reports_missing_frames(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    root = copy_of(datasets, "video", tmp_path)
    video = root / "session_0000" / "video.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (WIDTH, HEIGHT))
    for level in (60, 120, 180):
        writer.write(np.full((HEIGHT, WIDTH, 3), level, np.uint8))
    writer.release()
    frames = first_session("video", root)
    assert [f.rejected for f in frames] == [None] * 3 + [REASON_TRUNCATED] * 2
    assert [f.index for f in frames] == list(range(NUM_FRAMES))
    assert frames[4].source_path == f"{video}#frame=4"


def test_corrupt_ground_truth_is_an_error_naming_the_line(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    root = copy_of(datasets, "sessions", tmp_path)
    truth = root / "session_0000" / "ground_truth.jsonl"
    lines = truth.read_text().splitlines()
    lines[2] = json.dumps({**json.loads(lines[2]), "T_world_cam": [1.0, 2.0]})
    truth.write_text("\n".join(lines) + "\n")
    with pytest.raises(SourceError, match=f"{re.escape(str(truth))}:3: a pose needs 12"):
        first_session("sessions", root)


def test_jpeg_quality_is_checked(datasets: dict[str, Path]) -> None:
    ref = list_sessions("kitti-odometry", datasets["kitti-odometry"])[0]
    with pytest.raises(ValueError, match="jpeg_quality"):
        read_session(ref, jpeg_quality=0)
