"""Source adapters on small synthetic datasets written in each real layout.

Expected values come from outside the adapters: intrinsics by hand (KITTI's field of view at
any width, the principal point at the image centre, as in ``test_synth_layouts.py``), poses
from the synthetic sequence itself (``make_sequence(...).path.poses``), timestamps from the
layout's own conventions (file names, 10 Hz, 17 Hz) and images/depth via plain cv2 reads.
"""

from __future__ import annotations

import json
import re
import shutil
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
import pytest

from ingest.records import (
    REASON_BAD_INTRINSICS,
    REASON_EMPTY_FILE,
    REASON_NO_INTRINSICS,
    REASON_NOT_AN_IMAGE,
    REASON_TRUNCATED,
    REASON_UNREADABLE,
    FrameRecord,
    SessionRef,
)
from ingest.sources import (
    MIN_CHUNK_FRAMES,
    SOURCES,
    SourceError,
    chunk_session,
    list_sessions,
    plan_units,
    read_session,
)
from ingest.sources.common import numbered_files
from ingest.sources.kitti_raw import parse_timestamp
from ingest.synthetic import SynthConfig, make_sequence, write_dataset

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


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One small dataset per source (written once for the module)."""
    roots = {}
    for source, layout in LAYOUT.items():
        roots[source] = tmp_path_factory.mktemp(layout)
        write_dataset(CONFIG, layout, roots[source])
    return roots


@pytest.fixture(scope="module")
def sequences() -> list:
    return [make_sequence(CONFIG, i) for i in range(NUM_SEQUENCES)]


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


# --- listing ------------------------------------------------------------------------------


def test_sources_are_the_cli_names() -> None:
    assert sorted(SOURCES) == ALL_SOURCES


@pytest.mark.parametrize("source", ALL_SOURCES)
def test_list_sessions_names_each_session_once(source: str, datasets: dict[str, Path]) -> None:
    refs = list_sessions(source, datasets[source])
    assert [ref.name for ref in refs] == NAMES[source]
    assert all(ref.source == source for ref in refs)
    assert list_sessions(source, str(datasets[source])) == refs  # str roots too, same order


@pytest.mark.parametrize("source", ALL_SOURCES)
def test_listing_reads_no_file_contents(
    source: str, datasets: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("list_sessions read a file")

    monkeypatch.setattr(Path, "read_bytes", forbidden)
    monkeypatch.setattr(Path, "read_text", forbidden)
    monkeypatch.setattr(cv2, "imdecode", forbidden)
    monkeypatch.setattr(cv2, "VideoCapture", forbidden)
    assert len(list_sessions(source, datasets[source])) == NUM_SEQUENCES


def test_frame_files_are_in_number_order(tmp_path: Path) -> None:
    for name in ("10.png", "9.PNG", "b.png", "a.png", ".9.png", "notes.txt"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "8.png").mkdir()
    names = [p.name for p in numbered_files(tmp_path, (".png",))]
    assert names == ["9.PNG", "10.png", "a.png", "b.png"]  # numeric, then by name


def test_unknown_source_is_a_clear_error(datasets: dict[str, Path]) -> None:
    with pytest.raises(SourceError, match=r"unknown source 'kitti'.*kitti-odometry"):
        list_sessions("kitti", datasets["kitti-odometry"])
    with pytest.raises(SourceError, match="unknown source"):
        list(read_session(SessionRef("nuscenes", "a", "/x"), jpeg_quality=QUALITY))


@pytest.mark.parametrize("source", ALL_SOURCES)
def test_wrong_root_names_the_path_and_the_layout(
    source: str, datasets: dict[str, Path], tmp_path: Path
) -> None:
    other = "cityscapes" if source != "cityscapes" else "sessions"
    with pytest.raises(SourceError, match=f"{re.escape(str(datasets[other]))}.*expected"):
        list_sessions(source, datasets[other])
    missing = re.escape(str(tmp_path / "missing"))
    with pytest.raises(SourceError, match=f"{missing} is not a folder"):
        list_sessions(source, tmp_path / "missing")


def test_kitti_raw_root_may_be_one_date_folder(datasets: dict[str, Path]) -> None:
    refs = list_sessions("kitti-raw", datasets["kitti-raw"] / "2030_01_01")
    assert [ref.name for ref in refs] == NAMES["kitti-raw"]


def test_video_folder_with_two_videos_is_an_error(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    root = copy_of(datasets, "video", tmp_path)
    shutil.copy(root / "session_0000" / "video.mp4", root / "session_0000" / "other.mp4")
    with pytest.raises(SourceError, match="one video per session folder"):
        list_sessions("video", root)


# --- frames, time, intrinsics, ground truth ------------------------------------------------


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


# --- bad input -----------------------------------------------------------------------------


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


@pytest.fixture(scope="module")
def long_sessions(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One session per source, long enough for three chunks of MIN_CHUNK_FRAMES."""
    config = SynthConfig(num_sequences=1, num_frames=14, width=WIDTH, height=HEIGHT, seed=4)
    roots = {}
    for source, layout in LAYOUT.items():
        roots[source] = tmp_path_factory.mktemp(f"long-{layout}")
        write_dataset(config, layout, roots[source])
    return roots


@pytest.mark.parametrize("source", ALL_SOURCES)
def test_chunks_read_exactly_their_part_of_a_session(
    source: str, long_sessions: dict[str, Path]
) -> None:
    ref = list_sessions(source, long_sessions[source])[0]
    whole = list(read_session(ref, jpeg_quality=QUALITY))
    count = SOURCES[source].count_frames(ref)
    if source == "video":  # counted only by decoding: one unit however long
        assert count is None
        assert chunk_session(ref, MIN_CHUNK_FRAMES) == [ref]
        return
    assert count == len(whole) == 14
    chunks = chunk_session(ref, MIN_CHUNK_FRAMES)
    assert len(chunks) == 3
    assert [c.unit for c in chunks] == [f"{ref.name}.c{i:04d}" for i in range(len(chunks))]
    sizes = [c.stop - c.start for c in chunks]
    assert max(sizes) <= MIN_CHUNK_FRAMES and max(sizes) - min(sizes) <= 1  # balanced
    parts = [list(read_session(c, jpeg_quality=QUALITY)) for c in chunks]
    assert [c[0].index for c in parts] == [c.start for c in chunks]
    glued = [record for part in parts for record in part]
    assert [r.source_path for r in glued] == [r.source_path for r in whole]
    assert [r.index for r in glued] == [r.index for r in whole]
    assert [r.jpeg for r in glued] == [r.jpeg for r in whole]


def test_short_sessions_and_chunking_off_stay_whole(datasets: dict[str, Path]) -> None:
    ref = list_sessions("sessions", datasets["sessions"])[0]
    assert chunk_session(ref, 0) == [ref]
    assert chunk_session(ref, 10_000) == [ref]
    with pytest.raises(ValueError, match="chunk_frames"):
        chunk_session(ref, MIN_CHUNK_FRAMES - 1)
    refs = list_sessions("sessions", datasets["sessions"])
    units = plan_units(refs, MIN_CHUNK_FRAMES)
    assert [u.name for u in units] == sorted(u.name for u in units)  # session, then chunk
    assert {u.name for u in units} == {r.name for r in refs}
