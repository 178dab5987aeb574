"""Source adapters: frames in time order with their intrinsics and ground truth, by each layout's
conventions (datasets and expected values: ``tests/source_datasets.py``)."""

from __future__ import annotations

import json
import shutil
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
import pytest
from source_datasets import (
    ALL_SOURCES,
    CITYSCAPES_HZ,
    FRAME_DT_S,
    HEIGHT,
    K_EXPECTED,
    MAX_JPEG_ERROR,
    NUM_FRAMES,
    PNG_SOURCES,
    POSE_ATOL,
    QUALITY,
    RAW_START_S,
    SESSION_SPACING_S,
    WIDTH,
    copy_of,
    decode,
    first_session,
    read_all,
    session_frame_files,
)

from ingest.records import REASON_NO_INTRINSICS
from ingest.sources import list_sessions, read_session
from ingest.sources.kitti_raw import parse_timestamp


def expected_times(source: str, sequence: int, root: Path) -> np.ndarray:
    """(N,) seconds by each layout's convention, derived without the adapter."""
    k = np.arange(NUM_FRAMES)
    if source == "kitti-odometry":
        return k * FRAME_DT_S  # times.txt starts at 0
    if source == "kitti-raw":
        return RAW_START_S + SESSION_SPACING_S * sequence + k * FRAME_DT_S
    if source == "cityscapes":
        return k / CITYSCAPES_HZ
    folder = root / f"session_{sequence:04d}"
    if source == "sessions":
        return np.array(sorted(int(p.stem) for p in (folder / "images").iterdir())) / 1e9
    rows = [json.loads(line) for line in (folder / "ground_truth.jsonl").read_text().splitlines()]
    return np.array([row["timestamp_ns"] for row in rows]) / 1e9


@pytest.mark.parametrize("source", ALL_SOURCES)
def test_frames_in_time_order_with_k_and_poses(
    source: str, datasets: dict[str, Path], sequences: list
) -> None:
    sessions = read_all(source, datasets[source])
    for i, (name, frames) in enumerate(sessions.items()):
        assert [f.index for f in frames] == list(range(NUM_FRAMES))
        assert all(f.rejected is None and f.session == name for f in frames)
        times = np.array([f.timestamp_s for f in frames])
        assert np.all(np.diff(times) > 0)
        np.testing.assert_allclose(times, expected_times(source, i, datasets[source]), atol=1e-6)
        for frame, pose in zip(frames, sequences[i].path.poses, strict=True):
            assert (frame.width, frame.height) == (WIDTH, HEIGHT)
            assert frame.K.dtype == np.float64
            np.testing.assert_allclose(frame.K, K_EXPECTED, rtol=1e-9)
            np.testing.assert_allclose(frame.K, sequences[i].camera.K, rtol=1e-9)
            np.testing.assert_allclose(frame.pose, pose, atol=POSE_ATOL)


@pytest.mark.parametrize("source", ["sessions", "video"])
def test_moved_comes_from_the_ground_truth(source: str, datasets: dict[str, Path]) -> None:
    frames = first_session(source, datasets[source])
    truth = datasets[source] / "session_0000" / "ground_truth.jsonl"
    moved = [json.loads(line)["moved"] for line in truth.read_text().splitlines()]
    assert moved[0] is None
    assert [f.moved for f in frames] == moved


def test_sessions_pass_jpeg_bytes_through(datasets: dict[str, Path]) -> None:
    frames = first_session("sessions", datasets["sessions"])
    files = session_frame_files(datasets["sessions"])
    assert [f.source_path for f in frames] == [str(p) for p in files]
    assert [f.jpeg for f in frames] == [p.read_bytes() for p in files]


@pytest.mark.parametrize("source", [*PNG_SOURCES, "video"])
def test_encoded_sources_give_decodable_jpegs_of_the_image(
    source: str, datasets: dict[str, Path]
) -> None:
    frames = first_session(source, datasets[source])
    for frame in frames:
        image = decode(frame.jpeg)  # BGR, like the reference read below
        assert image.shape == (HEIGHT, WIDTH, 3)
        if source == "video":
            assert frame.source_path.endswith(f"video.mp4#frame={frame.index}")
            continue  # the mp4 is lossy itself; size and decodability are the check
        reference = cv2.imread(frame.source_path, cv2.IMREAD_COLOR)
        assert np.abs(image.astype(float) - reference).mean() < MAX_JPEG_ERROR


@pytest.mark.parametrize(
    ("source", "depth_dir"),
    [("kitti-odometry", "depth_2"), ("kitti-raw", "proj_depth/groundtruth/image_02")],
)
def test_gt_depth_from_kitti_depth_pngs(
    source: str, depth_dir: str, datasets: dict[str, Path]
) -> None:
    for frame in first_session(source, datasets[source]):
        image = Path(frame.source_path)
        folder = image.parent.parent if source == "kitti-odometry" else image.parents[2]
        raw = cv2.imread(str(folder / depth_dir / image.name), cv2.IMREAD_UNCHANGED)
        assert frame.depth.dtype == np.float32
        np.testing.assert_array_equal(frame.depth, raw / 256.0)  # KITTI: metres x 256
        assert (frame.depth > 0).any()


def test_optional_ground_truth_may_be_absent(datasets: dict[str, Path], tmp_path: Path) -> None:
    # Real KITTI test sequences have no poses; real fleet logs no ground truth at all.
    kitti = copy_of(datasets, "kitti-odometry", tmp_path)
    shutil.rmtree(kitti / "poses")
    shutil.rmtree(kitti / "sequences" / "00" / "depth_2")
    sessions = copy_of(datasets, "sessions", tmp_path)
    (sessions / "session_0000" / "ground_truth.jsonl").unlink()
    for source, root in (("kitti-odometry", kitti), ("sessions", sessions)):
        frames = first_session(source, root)
        assert len(frames) == NUM_FRAMES
        assert all(f.rejected is None and f.pose is None and f.depth is None for f in frames)


def test_session_file_not_named_by_time_uses_the_ground_truth_time(
    datasets: dict[str, Path], sequences: list, tmp_path: Path
) -> None:
    root = copy_of(datasets, "sessions", tmp_path)
    files = session_frame_files(root)
    files[2].rename(files[2].with_name("front_camera.jpg"))
    truth = root / "session_0000" / "ground_truth.jsonl"
    rows = [json.loads(line) for line in truth.read_text().splitlines()]
    rows[2]["image"] = "images/front_camera.jpg"
    truth.write_text("".join(json.dumps(row) + "\n" for row in rows))
    frames = first_session("sessions", root)
    assert frames[2].source_path.endswith("front_camera.jpg")
    assert frames[2].timestamp_s == rows[2]["timestamp_ns"] / 10**9
    np.testing.assert_allclose(frames[2].pose, sequences[0].path.poses[2], atol=POSE_ATOL)


def test_kitti_poses_are_moved_from_cam0_to_cam2(
    datasets: dict[str, Path], sequences: list, tmp_path: Path
) -> None:
    # Real KITTI: P2 = K [I | t] with t = (0.06, 0, 0) m roughly; poses are cam0's.
    root = copy_of(datasets, "kitti-odometry", tmp_path)
    calib = root / "sequences" / "00" / "calib.txt"
    t = np.array([0.06, -0.001, 0.003])
    P2 = np.hstack([K_EXPECTED, (K_EXPECTED @ t)[:, None]])
    lines = [ln for ln in calib.read_text().splitlines() if not ln.startswith("P2:")]
    calib.write_text("\n".join([*lines, "P2: " + " ".join(f"{v:.12e}" for v in P2.ravel())]))
    T_cam0_cam2 = np.eye(4)
    T_cam0_cam2[:3, 3] = -t  # cam2's centre in cam0 coordinates: x0 = x2 - t
    frames = first_session("kitti-odometry", root)
    for frame, T_world_cam0 in zip(frames, sequences[0].path.poses, strict=True):
        np.testing.assert_allclose(frame.pose, T_world_cam0 @ T_cam0_cam2, atol=1e-9)


def test_kitti_raw_timestamps_keep_nanoseconds() -> None:
    whole = datetime(2011, 9, 26, 13, 2, 25, tzinfo=UTC).timestamp()
    assert parse_timestamp("2011-09-26 13:02:25.964389445") == pytest.approx(
        whole + 0.964389445, abs=1e-6
    )
    assert parse_timestamp("2011-09-26 13:02:25") == whole
    assert parse_timestamp("not a time") is None


def test_cityscapes_gap_starts_a_new_session_with_one_camera_file(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    # Real Cityscapes: 30-frame snippets, gaps between snippets of one sequence, and a
    # camera.json only for the annotated frame of each snippet.
    root = copy_of(datasets, "cityscapes", tmp_path)
    city = Path("train") / "synthcity"
    (root / "leftImg8bit_sequence" / city / "synthcity_000000_000002_leftImg8bit.png").unlink()
    for frame in (0, 1, 3):
        (root / "camera" / city / f"synthcity_000000_{frame:06d}_camera.json").unlink()
    refs = list_sessions("cityscapes", root)
    assert [r.name for r in refs][:2] == [
        "train_synthcity_000000_000000",
        "train_synthcity_000000_000003",
    ]
    first, second = (list(read_session(r, jpeg_quality=QUALITY)) for r in refs[:2])
    assert [f.index for f in first] == [0, 1] and [f.index for f in second] == [0, 1]
    assert [f.timestamp_s for f in second] == [3 / CITYSCAPES_HZ, 4 / CITYSCAPES_HZ]
    assert first[0].rejected == REASON_NO_INTRINSICS  # frames 0..1 lost their camera files
    assert "synthcity_000000_000000_leftImg8bit.png" in first[0].detail
    assert all(f.rejected is None for f in second)  # 000004's camera file serves the snippet
    np.testing.assert_allclose(second[0].K, K_EXPECTED, rtol=1e-9)
