"""A dependency-free text progress line for long generation runs (tqdm is not a dependency)."""

from __future__ import annotations

import time
from typing import TextIO

BAR_WIDTH = 28
TTY_INTERVAL_S = 0.1  # redraw rate on a terminal
LOG_INTERVAL_S = 5.0  # line rate when stderr is a file or a pipe


class ProgressLine:
    """Draw ``label [#####.....] done/total unit  rate/s  ETA`` on a text stream.

    On a terminal the line is redrawn in place; otherwise a full line is written every few
    seconds, so logs stay readable.
    """

    def __init__(self, label: str, stream: TextIO, unit: str = "frames") -> None:
        self.label = label
        self.stream = stream
        self.unit = unit
        self.start = time.perf_counter()
        self.last = -float("inf")
        self.interactive = bool(getattr(stream, "isatty", lambda: False)())

    def __call__(self, done: int, total: int) -> None:
        """Report progress; draws at most every ``TTY_INTERVAL_S`` / ``LOG_INTERVAL_S``."""
        now = time.perf_counter()
        interval = TTY_INTERVAL_S if self.interactive else LOG_INTERVAL_S
        if done < total and now - self.last < interval:
            return
        self.last = now
        elapsed = max(now - self.start, 1e-9)
        rate = done / elapsed
        eta = (total - done) / rate if rate > 0 else float("inf")
        filled = int(BAR_WIDTH * done / max(total, 1))
        bar = "#" * filled + "." * (BAR_WIDTH - filled)
        text = f"{self.label} [{bar}] {done}/{total} {self.unit} {rate:5.1f}/s ETA {eta:4.0f} s"
        end = "\n" if done >= total or not self.interactive else ""
        self.stream.write(("\r" if self.interactive else "") + text + end)
        self.stream.flush()
