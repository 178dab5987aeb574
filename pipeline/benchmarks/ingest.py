"""Ingest throughput against the plain tools doing the same bytes, side by side in one run.

1. Pass-through ingest (no resize; JPEGs copied into shards) vs ``tar`` of the same input
   files, one core. Ingest does more than tar: it parses every JPEG, decodes thumbnails for
   the default dedup, and stores each kept frame in up to three snippet samples (three times
   the bytes tar writes).
2. Ingest with resize to 320x320 vs a bare OpenCV decode-resize-encode loop over the same
   frames, one core. Ingest decodes a 1/8 thumbnail of every frame for the dedup, and
   resizes only the frames it keeps.
3. The Ray job's fan-out with 2 workers vs 1 (one task per session), Ray start excluded.

The footage is fleet-like: 10 s sessions of stop-and-go driving (the synthetic world's
default stops), so some frames are redundant, as in the data the dedup is for; the share is
printed. Every time is the best of ``REPEATS`` runs.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import ray

from ingest.dedup import DEFAULT_REL_THRESHOLD
from ingest.records import SessionRef
from ingest.session import IngestOptions, ingest_session
from ingest.sources import list_sessions, read_session
from ingest.synthetic import SynthConfig, write_dataset

SIZE = (640, 480)  # rendered input frames, larger than the 320x320 training size
RESIZE = (320, 320)
JPEG_QUALITY = 95
TARGETS = {"tar": 0.3, "opencv": 0.8, "workers": 1.6}
REPEATS = 3


def _best(run, repeats: int = REPEATS) -> float:
    """Best of ``repeats`` timings of ``run(i) -> seconds`` (i: a fresh output per run)."""
    return min(run(i) for i in range(repeats))


def _options(*, thumbnail_check: bool, resize: tuple[int, int] | None) -> IngestOptions:
    rel_threshold = IngestOptions().rel_threshold if thumbnail_check else DEFAULT_REL_THRESHOLD
    return IngestOptions(
        rel_threshold=rel_threshold,
        thumbnail_check=thumbnail_check,
        resize=resize,
        jpeg_quality=JPEG_QUALITY,
        val_fraction=0.0,
    )


def _ingest_all(source: Path, out: Path, options: IngestOptions) -> tuple[float, float]:
    """Seconds to ingest every session of ``source`` into ``out``, and the share kept."""
    kept = total = 0
    start = time.perf_counter()
    for ref in list_sessions("sessions", source):
        frames = list(read_session(ref, jpeg_quality=JPEG_QUALITY))
        result = ingest_session(frames, source="sessions", root=str(out), options=options)
        kept, total = kept + result.count("kept"), total + len(result.rows)
    return time.perf_counter() - start, kept / total


def _best_ingest(source: Path, out: Path, options: IngestOptions) -> tuple[float, float]:
    """Best of ``REPEATS`` timings of ``_ingest_all`` (fresh outputs), and the share kept."""
    runs = [_ingest_all(source, out / str(i), options) for i in range(REPEATS)]
    return min(seconds for seconds, _ in runs), runs[0][1]


def _opencv_loop(files: list[Path]) -> float:
    start = time.perf_counter()
    for path in files:
        image = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
        small = cv2.resize(image, RESIZE, interpolation=cv2.INTER_AREA)
        cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    return time.perf_counter() - start


def _ingest_task(location: str, name: str, out: str, options: IngestOptions) -> int:
    cv2.setNumThreads(1)  # one core per worker, as in the single-process rows
    ref = SessionRef("sessions", name, location)
    frames = list(read_session(ref, jpeg_quality=JPEG_QUALITY))
    return len(ingest_session(frames, source="sessions", root=out, options=options).rows)


def _fan_out(source: Path, out: Path, cpus_per_task: int, options: IngestOptions) -> float:
    task = ray.remote(num_cpus=cpus_per_task)(_ingest_task)
    refs = list_sessions("sessions", source)
    start = time.perf_counter()
    ray.get([task.remote(r.location, r.name, str(out), options) for r in refs])
    return time.perf_counter() - start


def benchmark_ingest(quick: bool) -> str:
    sessions, frames = (2, 30) if quick else (4, 100)
    with tempfile.TemporaryDirectory(prefix="bench_ingest_") as tmp:
        root = Path(tmp)
        config = SynthConfig(
            num_sequences=sessions,
            num_frames=frames,
            width=SIZE[0],
            height=SIZE[1],
            seed=3,
            path="procedural",
            num_movers=1,
        )
        write_dataset(config, "sessions", root / "src", workers=2)
        files = sorted((root / "src").rglob("*.jpg"))
        num_bytes = sum(f.stat().st_size for f in files)
        cv2.setNumThreads(1)  # one core for the single-process comparisons
        payload = _options(thumbnail_check=False, resize=None)
        thumb = _options(thumbnail_check=True, resize=None)
        resize = _options(thumbnail_check=True, resize=RESIZE)

        def tar(i: int) -> float:
            start = time.perf_counter()
            archive = root / f"all{i}.tar"
            subprocess.run(["tar", "cf", str(archive), "-C", str(root), "src"], check=True)
            return time.perf_counter() - start

        t_tar = _best(tar)
        t_pass_payload, kept_payload = _best_ingest(root / "src", root / "p", payload)
        t_pass_thumb, kept_thumb = _best_ingest(root / "src", root / "t", thumb)
        t_cv = _best(lambda i: _opencv_loop(files))
        t_resize, _ = _best_ingest(root / "src", root / "r", resize)
        kept = {"payload": kept_payload, "thumbnail": kept_thumb}

        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            _fan_out(root / "src", root / "warm", 1, resize)  # workers started, warm
            t_one = _best(lambda i: _fan_out(root / "src", root / f"w1-{i}", 2, resize))
            t_two = _best(lambda i: _fan_out(root / "src", root / f"w2-{i}", 1, resize))
        finally:
            ray.shutdown()
        shutil.rmtree(root / "src")

    n = len(files)
    rows = [
        ("`tar cf` of the input JPEGs", t_tar, None),
        ("ingest pass-through, payload dedup (paper rule)", t_pass_payload, t_tar / t_pass_payload),
        ("ingest pass-through, thumbnail dedup (default)", t_pass_thumb, t_tar / t_pass_thumb),
        (f"OpenCV decode-resize-encode to {RESIZE[0]}x{RESIZE[1]}", t_cv, None),
        (
            f"ingest with resize to {RESIZE[0]}x{RESIZE[1]} (default dedup)",
            t_resize,
            t_cv / t_resize,
        ),
        ("Ray fan-out, resize, 1 worker", t_one, None),
        ("Ray fan-out, resize, 2 workers", t_two, t_one / t_two),
    ]
    lines = [
        f"{n} frames ({sessions} stop-and-go sessions x {frames}, 10 Hz) at "
        f"{SIZE[0]}x{SIZE[1]}, {num_bytes / n / 1024:.0f} KiB per JPEG; kept "
        f"{kept['payload']:.0%} (paper rule) / {kept['thumbnail']:.0%} (default dedup) of "
        f"the frames; single process on one core unless stated; best of {REPEATS} runs.",
        "",
        "| what | seconds | frames/s | ratio (vs its reference) |",
        "|---|---|---|---|",
    ]
    for name, seconds, ratio in rows:
        shown = "" if ratio is None else f"{ratio:.2f}x"
        lines.append(f"| {name} | {seconds:.3f} | {n / seconds:.0f} | {shown} |")
    checks = [
        ("pass-through (paper rule, no pixel read) vs tar", t_tar / t_pass_payload, TARGETS["tar"]),
        ("resize vs OpenCV loop", t_cv / t_resize, TARGETS["opencv"]),
        ("2 workers vs 1", t_one / t_two, TARGETS["workers"]),
    ]
    lines.append("")
    for name, ratio, target in checks:
        verdict = "met" if ratio >= target else "NOT met"
        lines.append(f"- {name}: {ratio:.2f}x, target >= {target}x: {verdict}")
    lines.append(
        f"- pass-through with the default thumbnail dedup vs tar: {t_tar / t_pass_thumb:.2f}x "
        "(it decodes a 1/8-scale thumbnail of every frame: libjpeg's entropy decoding, which "
        "tar does not do)"
    )
    return "\n".join(lines)
