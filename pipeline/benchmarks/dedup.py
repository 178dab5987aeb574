"""Calibration and speed of the ingest dedup (``jobs/benchmark.py dedup``).

Renders labelled synthetic ``sessions`` (their ground truth says which frames had no
ego-motion) into a temp dir, sweeps the thresholds of the paper's payload-size rule and of
the thumbnail check against that truth, and times the payload parse and the decision on JPEG
bytes already in memory. ``benchmark_dedup`` returns a Markdown body for BENCHMARKS.md;
``python -m pipeline.benchmarks.dedup [--quick]`` prints it.
"""

from __future__ import annotations

import functools
import json
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ingest.dedup import (
    DEFAULT_PREFILTER_THRESHOLD,
    DEFAULT_REL_THRESHOLD,
    DEFAULT_THUMB_THRESHOLD,
    THUMB_LEVEL_DELTA,
    dedup,
    payload_dedup,
    precision_recall,
    thumbnail,
)
from ingest.jpeg import inspect_jpeg, jpeg_payload_size
from ingest.synthetic import SynthConfig, write_dataset
from ingest.synthetic.layouts import JPEG_QUALITY

WIDTH, HEIGHT = 320, 320  # the paper's pre-training size
QUICK_SESSIONS, FULL_SESSIONS = (2, 80), (6, 150)  # (sessions, frames each)
NOISY_STD, NOISY_SESSIONS = 2.0, 3  # the "±2 DN" of docs/ecosystem.md #31
PAYLOAD_SWEEP = (0.0005, 0.001, 0.002, 0.003, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.03, 0.05)
THUMB_SWEEP = (0.005, 0.01, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3)
PREFILTER_SWEEP = (0.005, 0.01, 0.02, 0.05, None)  # None: no pre-filter
MAD_SWEEP = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.5, 2.0)
LEVEL_DELTAS = (1, 2, 3)
NO_PREFILTER = float("inf")  # every frame goes to the thumbnail check
TARGET_FPS = 100_000  # target: parse + dedup decision on JPEG sources, one core
MIN_TIMED_S = 0.2  # each of the 3 timings of a rate runs at least this long
THUMB_TIMING_FRAMES = 50
FLEET_FRAME_KIB = 400  # a ~1936x1216 camera frame at high quality, to extrapolate the rate

Scores = tuple[float, float, float]  # precision, recall, F1 of "redundant"


@dataclass(frozen=True)
class Session:
    """One labelled session in memory."""

    jpegs: list[bytes]
    sizes: np.ndarray  # (N,) payload bytes
    thumbs: list[np.ndarray]  # N (h, w) uint8
    redundant: np.ndarray  # (N,) bool truth: no motion since frame k - 1 (frame 0: False)


def _load_session(folder: Path) -> Session:
    with (folder / "ground_truth.jsonl").open() as lines:
        records = [json.loads(line) for line in lines]
    jpegs = [(folder / r["image"]).read_bytes() for r in records]
    return Session(
        jpegs=jpegs,
        sizes=np.array([jpeg_payload_size(d) for d in jpegs]),
        thumbs=[thumbnail(d) for d in jpegs],
        redundant=np.array([r["moved"] is False for r in records]),
    )


def _render(config: SynthConfig) -> list[Session]:
    with tempfile.TemporaryDirectory(prefix="bench_dedup_") as tmp:
        write_dataset(config, "sessions", tmp)
        return [_load_session(folder) for folder in sorted(Path(tmp).glob("session_*"))]


KeepRule = Callable[[Session], np.ndarray]  # a session -> its (N,) keep mask


def _score(sessions: list[Session], keep_of: KeepRule) -> Scores:
    """Scores pooled over sessions; frame 0 (always kept, no label) is left out."""
    keep = np.concatenate([keep_of(s)[1:] for s in sessions])
    truth = np.concatenate([s.redundant[1:] for s in sessions])
    return precision_recall(keep, truth)


def _payload_keep(threshold: float) -> KeepRule:
    return lambda s: payload_dedup(s.sizes, rel_threshold=threshold)


def _combined_keep(
    fraction: float,
    prefilter: float = DEFAULT_PREFILTER_THRESHOLD,
    level_delta: int = THUMB_LEVEL_DELTA,
) -> KeepRule:
    return lambda s: (
        dedup(
            s.sizes,
            s.thumbs,
            rel_threshold=prefilter,
            thumb_threshold=fraction,
            level_delta=level_delta,
        ).keep
    )


def _mad_keep(threshold: float) -> KeepRule:
    """Alternative thumbnail rule: mean absolute difference to the last kept thumbnail."""

    def keep_of(session: Session) -> np.ndarray:
        keep = np.ones(len(session.thumbs), bool)
        ref = session.thumbs[0].astype(np.float32)
        for k in range(1, len(keep)):
            current = session.thumbs[k].astype(np.float32)
            if np.abs(current - ref).mean() < threshold:
                keep[k] = False
            else:
                ref = current
        return keep

    return keep_of


def _sweep(
    sessions: list[Session], rule: Callable[[float], KeepRule], thresholds: tuple[float, ...]
) -> list[tuple[float, Scores]]:
    return [(t, _score(sessions, rule(t))) for t in thresholds]


def _best(rows: list[tuple[float, Scores]]) -> tuple[float, Scores]:
    """The highest-F1 row (the first of equals: the strictest threshold)."""
    return max(rows, key=lambda row: row[1][2])


def _cells(scores: Scores) -> str:
    return " | ".join(f"{v:.3f}" for v in scores)


def _sweep_table(header: str, rows: list[tuple[float, Scores]], fmt: str) -> list[str]:
    return [
        f"| {header} | precision | recall | F1 |",
        "|---|---|---|---|",
        *(f"| {t:{fmt}} | {_cells(sc)} |" for t, sc in rows),
        "",
    ]


def _alternatives(sessions: list[Session]) -> list[tuple[str, float, Scores]]:
    """(rule, best threshold, scores) of each thumbnail statistic, no pre-filter."""
    rows = [("mean abs. difference (levels)", *_best(_sweep(sessions, _mad_keep, MAD_SWEEP)))]
    for delta in LEVEL_DELTAS:
        rule = functools.partial(_combined_keep, prefilter=NO_PREFILTER, level_delta=delta)
        best = _best(_sweep(sessions, rule, THUMB_SWEEP))
        rows.append((f"changed fraction, > {delta} levels", *best))
    return rows


def _prefilter_rows(sessions: list[Session], noisy: list[Session] | None) -> list[str]:
    total = sum(len(s.jpegs) for s in sessions)
    rows = []
    for prefilter in PREFILTER_SWEEP:
        value = NO_PREFILTER if prefilter is None else prefilter
        results = [
            dedup(s.sizes, s.thumbs, rel_threshold=value, thumb_threshold=DEFAULT_THUMB_THRESHOLD)
            for s in sessions
        ]
        compared = sum(int(np.isfinite(r.thumb_changed).sum()) for r in results)
        rule = _combined_keep(DEFAULT_THUMB_THRESHOLD, value)
        label = "none" if prefilter is None else f"{prefilter:.1%}"
        row = f"| {label} | {_cells(_score(sessions, rule))} | {compared / total:.0%} |"
        if noisy:
            row += f" {_score(noisy, rule)[1]:.3f} |"
        rows.append(row)
    return rows


def _calibration(sessions: list[Session], noisy: list[Session] | None) -> list[str]:
    payload = _sweep(sessions, _payload_keep, PAYLOAD_SWEEP)
    combined = _sweep(sessions, _combined_keep, THUMB_SWEEP)
    lines = [
        "### Payload size only (the paper's rule)",
        "",
        "Redundant when |payload - payload of the last kept frame| < threshold x the latter.",
        "",
        *_sweep_table("relative threshold", payload, ".2%"),
        "### Payload pre-filter AND thumbnail check",
        "",
        f"Redundant when the payload rule at {DEFAULT_PREFILTER_THRESHOLD:.0%} says so AND "
        f"fewer than *threshold* of the pixels of a 1/8-scale greyscale thumbnail moved by more "
        f"than {THUMB_LEVEL_DELTA} grey levels since the last kept frame.",
        "",
        *_sweep_table("changed-pixel threshold", combined, ".1%"),
        "Thumbnail statistics compared, each at the best threshold of its own sweep (no "
        "pre-filter):",
        "",
    ]
    alternatives = _alternatives(sessions)
    noisy_alternatives = _alternatives(noisy) if noisy else None
    header = "| statistic | best threshold | precision | recall | F1 |"
    if noisy_alternatives:
        header += f" best threshold at noise {NOISY_STD} | F1 at noise {NOISY_STD} |"
    lines += [header, _rule_line(header)]
    prefilter_header = "| pre-filter | precision | recall | F1 | compared |"
    if noisy:
        prefilter_header += f" recall at noise {NOISY_STD} |"
    for i, (name, t, sc) in enumerate(alternatives):
        row = f"| {name} | {t:g} | {_cells(sc)} |"
        if noisy_alternatives:
            _, noisy_t, noisy_sc = noisy_alternatives[i]
            row += f" {noisy_t:g} | {noisy_sc[2]:.3f} |"
        lines.append(row)
    lines += [
        "",
        f"Payload pre-filter under the thumbnail check (threshold {DEFAULT_THUMB_THRESHOLD:.1%}): "
        "*compared* = share of frames whose thumbnail the rule needs (the rest are kept on "
        "payload alone and never decoded).",
        "",
        prefilter_header,
        _rule_line(prefilter_header),
        *_prefilter_rows(sessions, noisy),
        "",
        *_defaults(sessions, noisy, payload, combined),
    ]
    return lines


def _rule_line(header: str) -> str:
    return "|" + "---|" * (header.count("|") - 1)


def _payload_spread(sessions: list[Session]) -> str:
    """How much payload sizes move between consecutive frames, standing and moving."""
    rel = np.concatenate([np.abs(np.diff(s.sizes)) / s.sizes[:-1] for s in sessions])
    standing = np.concatenate([s.redundant[1:] for s in sessions])
    return (
        f"Between consecutive frames the payload moves by {np.median(rel[standing]):.2%} "
        f"(median) and up to {rel[standing].max():.2%} while standing, by "
        f"{np.median(rel[~standing]):.2%} (median) while moving, and by less than "
        f"{np.percentile(rel[~standing], 10):.2%} in 10 % of the moving frames."
    )


def _slash(scores: Scores) -> str:
    return " / ".join(f"{v:.3f}" for v in scores)


def _defaults(
    sessions: list[Session],
    noisy: list[Session] | None,
    payload: list[tuple[float, Scores]],
    combined: list[tuple[float, Scores]],
) -> list[str]:
    paper = _score(sessions, _payload_keep(DEFAULT_REL_THRESHOLD))
    ours = _score(sessions, _combined_keep(DEFAULT_THUMB_THRESHOLD))
    best_payload, best_combined = _best(payload), _best(combined)
    half = [sc for _, sc in payload if sc[1] >= 0.5]
    precision_at_half = max(sc[0] for sc in half) if half else float("nan")
    paper_line = (
        f"- `DEFAULT_REL_THRESHOLD = {DEFAULT_REL_THRESHOLD}` (paper rule alone), precision / "
        f"recall / F1 here {_slash(paper)}; the sweep's best F1 is {best_payload[1][2]:.3f} at "
        f"{best_payload[0]:.2%}. **Payload size alone does not separate stops from motion "
        f"under sensor noise**: at every threshold that catches half the stops, at most "
        f"{precision_at_half:.0%} of the frames it calls redundant are. {_payload_spread(sessions)}"
    )
    ours_line = (
        f"- `DEFAULT_PREFILTER_THRESHOLD = {DEFAULT_PREFILTER_THRESHOLD}`, "
        f"`DEFAULT_THUMB_THRESHOLD = {DEFAULT_THUMB_THRESHOLD}`, "
        f"`THUMB_LEVEL_DELTA = {THUMB_LEVEL_DELTA}` (payload AND thumbnail), here "
        f"{_slash(ours)}; the sweep's best F1 is {best_combined[1][2]:.3f} at "
        f"{best_combined[0]:.1%}. A changed-pixel count beats a mean absolute difference, "
        "which moving cars in front of a standing camera inflate; more than 2 levels rather "
        "than 1 keeps the best threshold nearly where it is when the noise doubles. The "
        "pre-filter sits where recall stops depending on it."
    )
    lines = ["### Chosen defaults (`ingest/dedup.py`)", "", paper_line, ours_line]
    if noisy:
        paper_noisy = _score(noisy, _payload_keep(DEFAULT_REL_THRESHOLD))
        ours_noisy = _score(noisy, _combined_keep(DEFAULT_THUMB_THRESHOLD))
        lines.append(
            f"- The same defaults at sensor noise {NOISY_STD:g} levels ({len(noisy)} sessions, "
            f"seed 1): paper rule {_slash(paper_noisy)}, payload AND thumbnail "
            f"{_slash(ours_noisy)}."
        )
    return [*lines, ""]


class _LazyThumbs:
    """A sequence that decodes a frame's thumbnail only when ``dedup`` asks for it."""

    def __init__(self, jpegs: list[bytes]) -> None:
        self._jpegs = jpegs

    def __len__(self) -> int:
        return len(self._jpegs)

    def __getitem__(self, index: int) -> np.ndarray:
        return thumbnail(self._jpegs[index])


def _rate(fn: Callable[[], int]) -> float:
    """Items per second of ``fn`` (which returns how many it processed), best of three."""
    fn()  # warm-up
    best = 0.0
    for _ in range(3):
        items, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < MIN_TIMED_S:
            items += fn()
        best = max(best, items / elapsed)
    return best


def _speed(sessions: list[Session]) -> list[str]:
    jpegs = [d for s in sessions for d in s.jpegs]
    sizes = np.concatenate([s.sizes for s in sessions])
    mean_kib = float(np.mean([len(d) for d in jpegs])) / 1024

    def parse() -> int:
        for data in jpegs:
            jpeg_payload_size(data)
        return len(jpegs)

    def walk() -> int:
        for data in jpegs:
            inspect_jpeg(data)
        return len(jpegs)

    def decide() -> int:
        payload_dedup(sizes, rel_threshold=DEFAULT_REL_THRESHOLD)
        return len(sizes)

    def parse_and_decide() -> int:
        for s in sessions:
            found = np.array([jpeg_payload_size(d) for d in s.jpegs])
            payload_dedup(found, rel_threshold=DEFAULT_REL_THRESHOLD)
        return len(jpegs)

    def decode_thumbs() -> int:
        for data in jpegs[:THUMB_TIMING_FRAMES]:
            thumbnail(data)
        return len(jpegs[:THUMB_TIMING_FRAMES])

    def decode_full() -> int:
        for data in jpegs[:THUMB_TIMING_FRAMES]:
            cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        return len(jpegs[:THUMB_TIMING_FRAMES])

    def combined() -> int:
        for s in sessions:
            found = np.array([jpeg_payload_size(d) for d in s.jpegs])
            dedup(found, _LazyThumbs(s.jpegs), rel_threshold=DEFAULT_PREFILTER_THRESHOLD)
        return len(jpegs)

    timed = (
        ("payload parse only (`jpeg_payload_size`)", parse, True),
        ("for scale: full marker walk with scan search (`inspect_jpeg`)", walk, True),
        ("decision only (`payload_dedup` on sizes)", decide, False),
        ("**parse + decision** (paper rule)", parse_and_decide, True),
        ("thumbnail decode only (`thumbnail`)", decode_thumbs, True),
        ("for scale: full colour decode (`cv2.imdecode`)", decode_full, True),
        ("parse + pre-filter + lazy thumbnails (`dedup`)", combined, True),
    )
    rows, rates = [], {}
    for label, fn, reads_jpeg in timed:
        rates[fn] = fps = _rate(fn)
        throughput = f"{fps * mean_kib / 1024:.0f}" if reads_jpeg else "-"
        rows.append(f"| {label} | {fps:,.0f} | {1e6 / fps:.2f} | {throughput} |")
    end_to_end = rates[parse_and_decide]
    walk_fleet_fps = rates[walk] * mean_kib / FLEET_FRAME_KIB
    verdict = "met" if end_to_end >= TARGET_FPS else "**not met**"
    return [
        "### Speed",
        "",
        f"One core, JPEG bytes already in memory: {len(jpegs)} frames of {WIDTH}x{HEIGHT}, "
        f"quality {JPEG_QUALITY}, mean {mean_kib:.1f} KiB; best of 3 timings of >= "
        f"{MIN_TIMED_S} s.",
        "",
        "| what | frames/s | µs/frame | MiB/s of JPEG |",
        "|---|---|---|---|",
        *rows,
        "",
        f"Target >= {TARGET_FPS:,} frames/s for parse + decision: {verdict}. The parse reads "
        "no pixels and no scan data: it walks the headers to the first scan, and a baseline "
        "single-scan file's scan runs to the EOI at its end, so its cost does not grow with "
        "the file size. The full walk, which also searches the entropy-coded bytes for stray "
        "markers (a C regex), does grow with it: ~the MiB/s above / the file size "
        f"(~{walk_fleet_fps:,.0f} frames/s for a {FLEET_FRAME_KIB} KiB full-resolution fleet "
        "frame). The decision itself is negligible.",
    ]


def benchmark_dedup(quick: bool) -> str:
    """Calibrate and time the dedup on rendered sessions; return a Markdown body.

    Args:
        quick: 2 sessions of 80 frames and no noise check (a smoke run, about 15 s); the full
            run renders 6 sessions of 150 frames plus 3 noisier ones (about 2 minutes).
    """
    num_sessions, num_frames = QUICK_SESSIONS if quick else FULL_SESSIONS
    config = SynthConfig(
        num_sequences=num_sessions,
        num_frames=num_frames,
        width=WIDTH,
        height=HEIGHT,
        path="procedural",
        seed=0,
    )
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one core, as one ingest task per session has
    try:
        sessions = _render(config)
        noisy = None
        if not quick:
            noisy = _render(
                SynthConfig(
                    num_sequences=NOISY_SESSIONS,
                    num_frames=num_frames,
                    width=WIDTH,
                    height=HEIGHT,
                    path="procedural",
                    seed=1,
                    noise_std=NOISY_STD,
                )
            )
        labelled = sum(len(s.jpegs) - 1 for s in sessions)
        stopped = int(sum(int(s.redundant.sum()) for s in sessions))
        lines = [
            f"Data: {num_sessions} synthetic `sessions` x {num_frames} frames at "
            f"{WIDTH}x{HEIGHT}, 10 Hz, rendered on the fly: procedural stop-and-go paths "
            f"(stops every ~{config.stop_every_s:g} s for ~{config.stop_duration_s:g} s), "
            f"{config.num_movers} moving cars (they move while the camera stands), sensor "
            f"noise std {config.noise_std:g} grey level (the default), JPEG quality "
            f"{JPEG_QUALITY}, seed {config.seed}. Truth: `moved == false` in `ground_truth.jsonl` "
            f"(redundant); {stopped} of {labelled} labelled frames (frame 0 has no label). "
            "Scores pool all sessions; *precision* = share of frames called redundant that "
            "were, *recall* = share of redundant frames caught.",
            "",
            *_calibration(sessions, noisy),
            *_speed(sessions),
            "",
            f"Python {platform.python_version()}, OpenCV {cv2.__version__}.",
        ]
    finally:
        cv2.setNumThreads(threads)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(benchmark_dedup(quick="--quick" in sys.argv))
