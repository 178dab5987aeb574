"""The repository is self-contained: no tracked file names a path outside it.

A user's clone has nothing beside it, so a path that climbs out of the repository (a sibling
data folder, a document kept elsewhere, a developer machine's absolute path) works only on the
machine where it was written. Checked on the text of every tracked file.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Names of things that exist only beside a developer's checkout, never in a clone.
OUTSIDE_NAMES = re.compile(
    r"\.\./shared|shared/data|\"shared\" / \"data\"|METHOD\.md|ECOSYSTEM\.md|ECOSYSTEM #"
    r"|STYLE\.md|/work/"
)
# A relative path that starts by climbing: resolved against its file's folder, it must stay
# inside the repository.
CLIMBING_PATH = re.compile(r"(?<![\w./])((?:\.\./)+[\w.-][\w./-]*)")
BINARY_SUFFIXES = {".png", ".xz", ".gz", ".jpg", ".parquet"}


def tracked_text_files() -> list[Path]:
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: no list of tracked files")
    paths = [ROOT / name for name in listed.decode().split("\0") if name]
    return [p for p in paths if p.suffix not in BINARY_SUFFIXES and p.is_file()]


def test_no_tracked_file_names_a_path_outside_the_repository() -> None:
    this_file = Path(__file__).resolve()
    problems = []
    for path in tracked_text_files():
        if path.resolve() == this_file:  # the patterns above name what they look for
            continue
        text = path.read_text(errors="replace")
        for number, line in enumerate(text.splitlines(), start=1):
            where = f"{path.relative_to(ROOT)}:{number}"
            problems += [f"{where}: {m.group(0)!r}" for m in OUTSIDE_NAMES.finditer(line)]
            for match in CLIMBING_PATH.finditer(line):
                target = (path.parent / match.group(1)).resolve()
                if not target.is_relative_to(ROOT):
                    problems.append(f"{where}: {match.group(1)!r} leaves the repository")
    assert not problems, "\n".join(problems)


def test_the_check_sees_a_climbing_path(tmp_path: Path) -> None:
    """The patterns catch what they are for (guards the test against a broken regex)."""
    assert OUTSIDE_NAMES.search("see ../shared/data/kitti_odometry/poses")
    assert OUTSIDE_NAMES.search("(ECOSYSTEM #20)")
    climbing = [m.group(1) for m in CLIMBING_PATH.finditer("--gt ../x/09.txt and ./a/../b")]
    assert climbing == ["../x/09.txt"]
