"""Every layout read back by a minimal, independent parser: names, counts, calib values, truth.

The expected intrinsics are computed here by hand (KITTI's field of view at any width, the
principal point at the image centre), not taken from the library.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np
import pytest

from ingest.synthetic import SynthConfig, write_dataset

WIDTH, HEIGHT = 64, 48
FX = 718.856 / 1241.0 * WIDTH  # KITTI's horizontal field of view
CX, CY = (WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0
K_EXPECTED = np.array([[FX, 0.0, CX], [0.0, FX, CY], [0.0, 0.0, 1.0]])
SMALL = SynthConfig(num_sequences=2, num_frames=5, width=WIDTH, height=HEIGHT, seed=1)


def numbers(text: str) -> np.ndarray:
    return np.array([float(x) for x in text.split()])


def key_values(path: Path) -> dict[str, str]:
    """``key: values`` lines of a KITTI calibration file."""
    pairs = (line.split(":", 1) for line in path.read_text().splitlines() if ":" in line)
    return {key.strip(): value.strip() for key, value in pairs}


def read_png(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None, path
    return image


def road_depth_below_centre(row: int) -> float:
    """Hand arithmetic: a level camera 1.65 m over a flat road sees row v at 1.65 fy/(v-cy)."""
    return 1.65 * FX / (row - CY)


def tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("kitti")
    write_dataset(SMALL, "kitti", root)
    return root


def test_kitti_odometry_layout(kitti_root: Path) -> None:
    assert sorted(p.name for p in (kitti_root / "sequences").iterdir()) == ["00", "01"]
    assert sorted(p.name for p in (kitti_root / "poses").iterdir()) == ["00.txt", "01.txt"]
    for name in ("00", "01"):
        folder = kitti_root / "sequences" / name
        names = [f"{k:06d}.png" for k in range(5)]
        assert sorted(p.name for p in (folder / "image_2").iterdir()) == names
        assert sorted(p.name for p in (folder / "depth_2").iterdir()) == names
        calib = key_values(folder / "calib.txt")
        assert sorted(calib) == ["P0", "P1", "P2", "P3"]
        P = {k: numbers(v).reshape(3, 4) for k, v in calib.items()}
        for key in ("P0", "P2"):  # the rendered camera is cam0 and cam2
            np.testing.assert_allclose(P[key], np.hstack([K_EXPECTED, np.zeros((3, 1))]), rtol=1e-9)
        assert P["P3"][0, 3] == pytest.approx(-FX * 0.54)
        np.testing.assert_allclose(
            numbers((folder / "times.txt").read_text()), np.arange(5) * 0.1, atol=1e-9
        )
        poses = numbers((kitti_root / "poses" / f"{name}.txt").read_text()).reshape(5, 3, 4)
        np.testing.assert_allclose(poses[0], np.eye(4)[:3], atol=1e-12)
        image = read_png(folder / "image_2" / "000000.png")
        assert image.shape == (HEIGHT, WIDTH, 3) and image.dtype == np.uint8
        depth = read_png(folder / "depth_2" / "000000.png")
        assert depth.shape == (HEIGHT, WIDTH) and depth.dtype == np.uint16
        assert (depth[0] == 0).any(), "sky at the top: no value"
        bottom = depth[HEIGHT - 1, WIDTH // 2] / 256.0
        assert bottom == pytest.approx(road_depth_below_centre(HEIGHT - 1), rel=0.03)


def test_same_seed_same_bytes(kitti_root: Path, tmp_path: Path) -> None:
    write_dataset(SMALL, "kitti", tmp_path)
    assert tree_digest(tmp_path) == tree_digest(kitti_root)


def test_kitti_raw_layout(tmp_path: Path) -> None:
    write_dataset(SMALL, "kitti-raw", tmp_path)
    (date,) = list(tmp_path.iterdir())
    assert re.fullmatch(r"\d{4}_\d{2}_\d{2}", date.name)
    calib = key_values(date / "calib_cam_to_cam.txt")
    np.testing.assert_allclose(
        numbers(calib["P_rect_02"]).reshape(3, 4),
        np.hstack([K_EXPECTED, np.zeros((3, 1))]),
        rtol=1e-9,
    )
    np.testing.assert_allclose(numbers(calib["S_rect_02"]), [WIDTH, HEIGHT])
    drives = sorted(p for p in date.iterdir() if p.is_dir())
    assert [d.name for d in drives] == [f"{date.name}_drive_{k:04d}_sync" for k in (1, 2)]
    for drive in drives:
        data = sorted(p.name for p in (drive / "image_02" / "data").iterdir())
        assert data == [f"{k:010d}.png" for k in range(5)]
        stamps = (drive / "image_02" / "timestamps.txt").read_text().splitlines()
        times = [datetime.strptime(s[:26], "%Y-%m-%d %H:%M:%S.%f") for s in stamps]
        gaps = [(b - a).total_seconds() for a, b in itertools.pairwise(times)]
        np.testing.assert_allclose(gaps, 0.1, atol=1e-6)
        depth_dir = drive / "proj_depth" / "groundtruth" / "image_02"
        assert sorted(p.name for p in depth_dir.iterdir()) == data
        assert len((drive / "poses.txt").read_text().splitlines()) == 5


def test_cityscapes_layout(tmp_path: Path) -> None:
    write_dataset(SMALL, "cityscapes", tmp_path)
    (city_dir,) = list((tmp_path / "leftImg8bit_sequence" / "train").iterdir())
    pattern = re.compile(r"(?P<city>[a-z]+)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit\.png")
    parsed = [pattern.fullmatch(p.name) for p in sorted(city_dir.iterdir())]
    assert all(parsed) and len(parsed) == 10
    assert {m["city"] for m in parsed} == {city_dir.name}
    assert sorted({m["seq"] for m in parsed}) == ["000000", "000001"]
    for match in parsed:
        stem = f"{match['city']}_{match['seq']}_{match['frame']}"
        camera = json.loads(
            (tmp_path / "camera" / "train" / city_dir.name / f"{stem}_camera.json").read_text()
        )
        intrinsic = camera["intrinsic"]
        assert [intrinsic[k] for k in ("fx", "fy", "u0", "v0")] == pytest.approx([FX, FX, CX, CY])
        disparity = read_png(
            tmp_path / "disparity_sequence" / "train" / city_dir.name / f"{stem}_disparity.png"
        )
        assert disparity.dtype == np.uint16
    first = read_png(
        tmp_path
        / "disparity_sequence"
        / "train"
        / city_dir.name
        / f"{city_dir.name}_000000_000000_disparity.png"
    ).astype(np.float64)
    baseline = camera["extrinsic"]["baseline"]
    depth = FX * baseline / ((first[HEIGHT - 1, WIDTH // 2] - 1.0) / 256.0)
    assert depth == pytest.approx(road_depth_below_centre(HEIGHT - 1), rel=0.03)
    assert (first[0] == 0).any(), "sky: invalid disparity"


def read_session(folder: Path) -> tuple[dict, list[dict]]:
    intrinsics = json.loads((folder / "intrinsics.json").read_text())
    records = [
        json.loads(line) for line in (folder / "ground_truth.jsonl").read_text().splitlines()
    ]
    return intrinsics, records


def check_session_truth(intrinsics: dict, records: list[dict], num_frames: int) -> None:
    np.testing.assert_allclose(np.array(intrinsics["K"]), K_EXPECTED, rtol=1e-9)
    assert (intrinsics["width"], intrinsics["height"]) == (WIDTH, HEIGHT)
    assert [r["frame"] for r in records] == list(range(num_frames))
    stamps = np.array([r["timestamp_ns"] for r in records], np.int64)
    np.testing.assert_array_equal(np.diff(stamps), 100_000_000)
    poses = np.array([r["T_world_cam"] for r in records])
    assert records[0]["moved"] is None
    for previous, current, record in zip(poses[:-1], poses[1:], records[1:], strict=True):
        assert record["moved"] == bool(np.any(previous != current))


STOP_AND_GO = SynthConfig(
    num_sequences=2,
    num_frames=90,
    width=WIDTH,
    height=HEIGHT,
    seed=4,
    stop_every_s=2.0,
    stop_duration_s=2.0,
)


def test_sessions_layout_and_stationary_labels(tmp_path: Path) -> None:
    write_dataset(STOP_AND_GO, "sessions", tmp_path)
    sessions = sorted(p for p in tmp_path.iterdir())
    assert [s.name for s in sessions] == ["session_0000", "session_0001"]
    standing = 0
    for session in sessions:
        intrinsics, records = read_session(session)
        check_session_truth(intrinsics, records, 90)
        files = sorted(p.name for p in (session / "images").iterdir())
        assert files == sorted(f"{r['timestamp_ns']}.jpg" for r in records)
        assert all(re.fullmatch(r"\d{19}\.jpg", f) for f in files)
        for previous, record in itertools.pairwise(records):
            if record["moved"]:
                continue
            standing += 1
            a = cv2.imread(str(session / previous["image"])).astype(np.float32)
            b = cv2.imread(str(session / record["image"])).astype(np.float32)
            assert 0.0 < np.abs(a - b).mean() < 3.0, "standing: near-duplicates, not copies"
    assert standing >= 10, "stop-and-go sessions stand still for a while"


def test_video_layout(tmp_path: Path) -> None:
    config = SynthConfig(num_sequences=1, num_frames=6, width=WIDTH, height=HEIGHT, seed=2)
    write_dataset(config, "video", tmp_path / "first")
    (session,) = list((tmp_path / "first").iterdir())
    videos = [p for p in session.iterdir() if p.suffix in (".mp4", ".avi", ".mkv")]
    assert len(videos) == 1
    capture = cv2.VideoCapture(str(videos[0]))
    decoded = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        decoded.append(frame)
    capture.release()
    assert len(decoded) == 6 and decoded[0].shape == (HEIGHT, WIDTH, 3)
    intrinsics, records = read_session(session)
    check_session_truth(intrinsics, records, 6)
    write_dataset(config, "video", tmp_path / "again")
    assert tree_digest(tmp_path / "again") == tree_digest(tmp_path / "first"), "deterministic"


@pytest.mark.slow
def test_parallel_workers_write_the_same_bytes(tmp_path: Path) -> None:
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    write_dataset(SMALL, "sessions", serial, workers=1)
    write_dataset(SMALL, "sessions", parallel, workers=2)
    assert tree_digest(serial) == tree_digest(parallel)
