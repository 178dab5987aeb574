"""BENCHMARKS.md sections name what was measured: the command and the code's commit."""

from __future__ import annotations

import subprocess
from pathlib import Path

from pipeline.benchmarks.common import code_line, write_section


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=repo, capture_output=True, text=True, check=True
    ).stdout.strip()


def test_code_line_is_the_commit_and_says_when_tracked_code_differs(tmp_path: Path) -> None:
    (tmp_path / "jobs").mkdir()
    (tmp_path / "jobs" / "run.py").write_text("print(1)\n")
    (tmp_path / "notes.md").write_text("a\n")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    commit = _git(tmp_path, "rev-parse", "HEAD")[:12]
    assert code_line(tmp_path) == commit
    (tmp_path / "notes.md").write_text("b\n")  # not code: still the plain commit
    (tmp_path / "jobs" / "new.py").write_text("")  # untracked: not measured code either
    assert code_line(tmp_path) == commit
    (tmp_path / "jobs" / "run.py").write_text("print(2)\n")
    assert code_line(tmp_path) == f"{commit} with uncommitted changes"
    assert code_line(tmp_path / "nowhere").startswith("unknown")


def test_a_section_names_its_code_and_a_change_during_the_run(tmp_path: Path) -> None:
    path = tmp_path / "BENCHMARKS.md"
    write_section("x", "X (x)", "first body", "python jobs/benchmark.py x", path)
    text = path.read_text()
    assert "Command: `python jobs/benchmark.py x`" in text and "first body" in text
    assert f"; code {code_line()}." in text
    write_section("x", "X (x)", "second body", "cmd", path, code_at_start="0123456789ab")
    text = path.read_text()
    assert "second body" in text and "first body" not in text  # the section is replaced
    assert "code 0123456789ab, but the code changed during the run (now " in text
