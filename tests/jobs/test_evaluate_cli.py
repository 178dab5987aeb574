"""``jobs/evaluate.py``: table, JSON, formats, alignment names, errors, plot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ingest import kitti_gt
from jobs.evaluate import main
from pipeline.metrics import ALIGN_DESCRIPTIONS

REPO_ROOT = Path(__file__).resolve().parents[2]
REQUIRED_KEYS = {
    "t_rel", "r_rel", "segments", "ate5_mean", "ate5_std", "ate3_mean", "ate3_std",
    "ate_sim3_rmse", "per_length", "alignment",
}  # fmt: skip


def paths(sequence: str) -> tuple[Path, Path]:
    return (
        kitti_gt.pose_file(sequence),
        kitti_gt.example_estimate_file(sequence),
    )


def test_json_has_the_devkit_numbers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt, est = paths("09")
    out = tmp_path / "09.json"
    assert main(["--gt", str(gt), "--est", str(est), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result) >= REQUIRED_KEYS
    # Reference values: data README (official devkit; published snippet ATE; evo Sim(3)).
    assert result["t_rel"] == pytest.approx(2.606843, rel=1e-4)
    assert result["r_rel"] == pytest.approx(0.287709, rel=1e-4)
    assert result["segments"] == 958
    assert result["ate5_mean"] == pytest.approx(0.014165, abs=1e-5)
    assert result["ate_sim3_rmse"] == pytest.approx(10.729500, rel=1e-5)
    assert [row["length_m"] for row in result["per_length"]] == list(range(100, 801, 100))
    assert sum(row["segments"] for row in result["per_length"]) == 958
    assert result["alignment"]["mode"] == "none"
    table = capsys.readouterr().out
    assert "t_rel 2.6068 %" in table and "958 segments" in table


@pytest.mark.parametrize("mode", sorted(ALIGN_DESCRIPTIONS))
def test_each_alignment_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], mode: str
) -> None:
    gt, est = paths("10")
    out = tmp_path / "10.json"
    assert main(["--gt", str(gt), "--est", str(est), "--align", mode, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["alignment"]["mode"] == mode
    assert ALIGN_DESCRIPTIONS[mode] in result["alignment"]["description"]
    assert ALIGN_DESCRIPTIONS[mode] in capsys.readouterr().out


def test_tum_estimate_with_times(tmp_path: Path) -> None:
    # GT 04 written as TUM at 10 Hz and matched back by timestamp: every frame, zero drift.
    gt = kitti_gt.pose_file("04")
    rows = np.loadtxt(gt).reshape(-1, 3, 4)
    times = 0.1 * np.arange(len(rows))
    (tmp_path / "times.txt").write_text("".join(f"{t:.6e}\n" for t in times))
    # Identity orientations keep the hand-written TUM lines free of quaternion conversion;
    # positions are GT's, so position metrics must be exactly GT's.
    tum = "".join(
        f"{t} {x} {y} {z} 0 0 0 1\n" for t, (x, y, z) in zip(times, rows[:, :, 3], strict=True)
    )
    (tmp_path / "est.tum").write_text(tum)
    out = tmp_path / "04.json"
    argv = ["--gt", str(gt), "--est", str(tmp_path / "est.tum"), "--json", str(out)]
    assert main([*argv, "--times", str(tmp_path / "times.txt")]) == 0
    result = json.loads(out.read_text())
    assert result["frames_matched"] == len(rows) == 271  # README: 04 has 271 frames
    # Not 0 to 1e-12: GT's first pose is identity only to ~1e-10 (and symmetric, so not
    # exactly rigid), and re-expressing ~100 m positions in it moves them by ~1e-8 m.
    assert result["ate_se3_rmse"] < 1e-6


def test_partial_13_column_estimate(tmp_path: Path) -> None:
    gt, est = paths("10")
    lines = kitti_gt.read_text(est).splitlines()
    kept = [f"{i} {line}" for i, line in enumerate(lines) if i % 100 != 50]  # drop 12 frames
    (tmp_path / "partial.txt").write_text("\n".join(kept) + "\n")
    out = tmp_path / "p.json"
    assert main(["--gt", str(gt), "--est", str(tmp_path / "partial.txt"), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["frames_matched"] == 1201 - 12
    assert 0 < result["segments"] < 464


def test_bad_file_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt, _ = paths("10")
    bad = tmp_path / "bad.txt"
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    assert main(["--gt", str(gt), "--est", str(bad)]) == 2
    assert f"{bad}:2: 11 numbers" in capsys.readouterr().err


def test_runs_as_a_script_and_plots(tmp_path: Path) -> None:
    gt, est = paths("10")
    plot = tmp_path / "10.png"
    command = [sys.executable, "jobs/evaluate.py", "--gt", str(gt), "--est", str(est)]
    done = subprocess.run(
        [*command, "--plot", str(plot)], cwd=REPO_ROOT, capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr
    assert "464 segments" in done.stdout
    assert plot.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
