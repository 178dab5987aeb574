"""Source adapters: listing the sessions of each layout, and splitting long ones into chunks
(datasets and expected values: ``tests/source_datasets.py``)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import cv2
import pytest
from source_datasets import (
    ALL_SOURCES,
    HEIGHT,
    LAYOUT,
    NAMES,
    NUM_SEQUENCES,
    QUALITY,
    WIDTH,
    copy_of,
)

from ingest.records import SessionRef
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
from ingest.synthetic import SynthConfig, write_dataset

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
