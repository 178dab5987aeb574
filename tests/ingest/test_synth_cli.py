"""``jobs/synth.py``: every layout from the command line, clear errors for bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from ingest.synthetic import LAYOUTS
from jobs.synth import main

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--sequences", "1", "--frames", "2", "--size", "48x32", "--quiet", "--workers", "1"]
EXPECTED = {
    "kitti": "sequences/00/image_2/000001.png",
    "kitti-raw": "2030_01_01/2030_01_01_drive_0001_sync/image_02/data/0000000001.png",
    "cityscapes": "leftImg8bit_sequence/train/synthcity/synthcity_000000_000001_leftImg8bit.png",
    "sessions": "session_0000/ground_truth.jsonl",
    "video": "session_0000/video.mp4",
}


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_layout_from_the_command_line(layout: str, tmp_path: Path) -> None:
    assert main(["--layout", layout, "--out", str(tmp_path), *TINY]) == 0
    assert (tmp_path / EXPECTED[layout]).is_file()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--layout", "nuscenes"], "invalid choice"),
        (["--layout", "kitti", "--size", "320by320"], "WIDTHxHEIGHT"),
        (["--layout", "kitti", "--size", "1x1"], "at least 2x2"),
        (["--layout", "kitti", "--frames", "0"], "at least one"),
        (["--layout", "kitti", "--kitti-sequences", "12", "--path", "kitti"], "00-10"),
        (["--layout", "kitti", "--supersample", "9"], "supersample"),
    ],
)
def test_bad_input_is_a_clear_error(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--out", str(tmp_path / "out"), "--quiet"])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_frames_beyond_the_kitti_trajectory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit):
        main(
            [
                "--layout",
                "kitti",
                "--out",
                str(tmp_path),
                "--path",
                "kitti",
                "--kitti-sequences",
                "04",
                "--frames",
                "300",
                "--quiet",
            ]
        )
    assert "has 271 poses" in capsys.readouterr().err


def test_script_form_runs_in_parallel_with_a_progress_line(tmp_path: Path) -> None:
    """``python jobs/synth.py`` from the repo root, two worker processes."""
    result = subprocess.run(
        [
            sys.executable,
            "jobs/synth.py",
            "--layout",
            "sessions",
            "--out",
            str(tmp_path),
            "--sequences",
            "2",
            "--frames",
            "3",
            "--size",
            "32x32",
            "--workers",
            "2",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "6/6 frames" in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["session_0000", "session_0001"]


def test_module_form_help() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "jobs.synth", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0
    assert "--layout" in result.stdout and "--stop-every" in result.stdout
