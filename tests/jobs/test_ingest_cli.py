"""jobs/ingest.py as a user meets it: stale output refused, user errors in one line, bad
frames rejected one at a time and shown.

The refusals happen before Ray starts, so most tests here need no Ray; the one full run is
marked ``ray``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from ingest.provenance import PROVENANCE_FILE
from ingest.run import ingest_sequential
from ingest.session import IngestOptions
from ingest.synthetic import SynthConfig, write_dataset
from jobs import ingest as ingest_job
from pipeline.ingest_job import EXIT_REJECTIONS

REPO = Path(__file__).resolve().parents[2]
SIZE = {"width": 48, "height": 32}


def fleet(root: Path, seed: int = 1, sequences: int = 2) -> Path:
    write_dataset(SynthConfig(num_sequences=sequences, num_frames=20, seed=seed, **SIZE),
                  "sessions", root)  # fmt: skip
    return root


def job(
    capsys: pytest.CaptureFixture[str], source: Path, out: Path, *extra: str
) -> tuple[int, str]:
    """Run the job in this process; returns its exit code and stderr."""
    try:
        code = ingest_job.main(
            ["--source", "sessions", "--input", str(source), "--out", str(out), "--no-mlflow",
             *extra]
        )  # fmt: skip
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err


def files_of(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture
def ingested(tmp_path: Path) -> tuple[Path, Path]:
    """An input and a finished ingest of it with the job's default options."""
    source, out = fleet(tmp_path / "src"), tmp_path / "out"
    ingest_sequential("sessions", source, str(out), IngestOptions())
    return source, out


def test_same_session_names_from_another_render_are_refused(
    ingested: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source, out = ingested
    before = files_of(out)
    shutil.rmtree(source)
    fleet(source, seed=2)  # same folder, same session names, other frames
    code, err = job(capsys, source, out)
    assert code == 2
    (line,) = [ln for ln in err.splitlines() if "error" in ln]
    assert line.startswith(f"ingest: error: {out} holds an ingest of sessions {source}")
    assert "session session_0000's files changed" in line
    assert "use a new --out, or --overwrite" in line
    assert files_of(out) == before  # nothing touched


def test_other_options_on_the_same_input_are_refused(
    ingested: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    source, out = ingested
    before = files_of(out)
    code, err = job(capsys, source, out, "--dedup", "payload", "--resize", "24x16")
    assert code == 2
    assert "--resize (resize): null -> [24, 16]" in err
    assert "--thumbnail-check (thumbnail_check): true -> false" in err
    assert files_of(out) == before


@pytest.mark.ray
def test_another_input_is_refused_and_overwrite_removes_exactly_the_old_ingest(
    ingested: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, out = ingested
    other = fleet(tmp_path / "other", seed=3, sequences=1)
    (other / "session_0000").rename(other / "drive_a")  # other session names
    (out / "notes.txt").write_text("the user's own file")
    code, err = job(capsys, other, out)
    assert code == 2
    assert f'input: "{tmp_path / "src"}" -> "{other}"' in err
    assert "sessions: 2 -> 1 (new: drive_a; gone: session_0000, session_0001)" in err

    old_shards = {p.name for p in out.rglob("*.tar")}
    code = ingest_job.main(["--source", "sessions", "--input", str(other), "--out", str(out),
                            "--no-mlflow", "--workers", "1", "--overwrite"])  # fmt: skip
    assert code == 0
    assert (out / "notes.txt").read_text() == "the user's own file"
    new_shards = {p.name for p in out.rglob("*.tar")}
    assert new_shards and not new_shards & old_shards, "no orphaned shards of the old input"
    records = {p.name for p in (out / "_sessions").iterdir()}
    assert records == {"drive_a.json"}
    assert json.loads((out / PROVENANCE_FILE).read_text())["input"] == str(other)


def test_output_without_provenance_is_refused(
    ingested: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    source, out = ingested
    (out / PROVENANCE_FILE).unlink()
    code, err = job(capsys, source, out)
    assert code == 2 and f"{out} holds ingest output without {PROVENANCE_FILE}" in err


def bad_input(root: Path, kind: str) -> Path:
    """A missing path, a file, or an empty folder, given as --input."""
    path = root / kind
    if kind == "file":
        path.write_text("")
    elif kind == "empty":
        path.mkdir()
    return path


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        ("missing", "--input {root}/missing does not exist"),
        ("file", "--input {root}/file is not a folder"),
        ("empty", "{root}/empty does not look like a sessions root"),
    ],
)
def test_bad_input_is_one_line_within_a_second(
    kind: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = bad_input(tmp_path, kind)
    started = time.monotonic()
    code, err = job(capsys, source, tmp_path / "out")
    assert time.monotonic() - started < 1.0
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line.startswith("ingest: error: " + message.format(root=tmp_path))
    assert not (tmp_path / "out").exists()


def test_out_that_is_a_file_fails_before_ray(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = fleet(tmp_path / "src", sequences=1)
    (tmp_path / "out").write_text("")
    code, err = job(capsys, source, tmp_path / "out")
    assert code == 2 and f"--out {tmp_path / 'out'} is a file, not a folder" in err


@pytest.mark.parametrize("flag", ["--workers", "--shard-samples", "--jpeg-quality"])
def test_numbers_are_range_checked(
    flag: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = job(capsys, tmp_path, tmp_path / "out", flag, "0")
    assert code == 2 and f"argument {flag}: must be at least 1, got 0" in err


def test_a_depth_map_of_another_size_rejects_its_frame_only(tmp_path: Path) -> None:
    source, out = tmp_path / "kitti", tmp_path / "out"
    write_dataset(SynthConfig(num_sequences=1, num_frames=12, seed=4, **SIZE), "kitti", source)
    depth = sorted((source / "sequences" / "00" / "depth_2").iterdir())[5]
    small = cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)[:16, :24]
    cv2.imwrite(str(depth), np.ascontiguousarray(small))
    summary = ingest_sequential("kitti-odometry", source, str(out), IngestOptions())
    rows = pq.read_table(out / "manifest.parquet").to_pylist()
    assert summary["frames"] == len(rows) == 12
    (rejected,) = [row for row in rows if row["fate"] == "rejected"]
    assert rejected["reason"] == "invalid_depth"
    assert rejected["detail"] == f"{depth}: depth is 24x16, the image 48x32"
    assert summary["samples"] > 0


def test_a_sessions_frame_of_another_size_is_mixed_resolution(tmp_path: Path) -> None:
    source, out = fleet(tmp_path / "src", sequences=1), tmp_path / "out"
    intrinsics = source / "session_0000" / "intrinsics.json"
    intrinsics.write_text(json.dumps({**json.loads(intrinsics.read_text()), **SIZE}))
    frame = sorted((source / "session_0000" / "images").iterdir())[7]
    image = cv2.imread(str(frame))
    cv2.imwrite(str(frame), cv2.resize(image, (24, 16)))
    ingest_sequential("sessions", source, str(out), IngestOptions())
    rows = pq.read_table(out / "manifest.parquet").to_pylist()
    (rejected,) = [row for row in rows if row["fate"] == "rejected"]
    assert rejected["reason"] == "mixed_resolution"
    assert rejected["detail"] == f"{frame}: image is 24x16, {intrinsics} is for 48x32"


@pytest.mark.ray
def test_rejections_strict_and_an_empty_val_split_are_explained(tmp_path: Path) -> None:
    source, out = fleet(tmp_path / "src"), tmp_path / "out"
    frames = sorted((source / "session_0001" / "images").iterdir())
    for frame in frames[3:5]:
        frame.write_bytes(frame.read_bytes()[:200])  # truncated JPEGs
    done = subprocess.run(
        [sys.executable, "jobs/ingest.py", "--source", "sessions", "--input", str(source),
         "--out", str(out), "--no-mlflow", "--workers", "1", "--val-fraction", "0.1",
         "--strict"],
        cwd=REPO, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == EXIT_REJECTIONS, done.stderr[-2000:]
    assert "rejected frames by reason" in done.stdout
    assert "  truncated: 2 frames, e.g." in done.stdout
    assert str(frames[3]) in done.stdout and str(frames[4]) in done.stdout
    assert "ingest: --strict: 2 of 40 frames were rejected" in done.stderr
    assert "ingest: warning: the val split is empty" in done.stderr
    assert "--val-sessions" in done.stderr
    rows = pq.read_table(out / "manifest.parquet").to_pylist()
    assert {row["detail"] for row in rows if row["fate"] == "rejected"} == {
        row["detail"] for row in rows if row["reason"] == "truncated"
    }
    assert all(row["detail"] is None for row in rows if row["fate"] != "rejected")
