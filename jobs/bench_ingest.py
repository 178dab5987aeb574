"""Ingest throughput against the plain tools doing the same bytes, side by side in one run.

1. Pass-through ingest (no resize; JPEGs copied into shards) vs ``tar`` of the same input
   files, one core. Ingest does more than tar: it parses every JPEG, decodes thumbnails for
   the default dedup, and stores each kept frame in up to three snippet samples.
2. Ingest with resize to 320x320 vs a bare OpenCV decode-resize-encode loop over the same
   frames, one core.
3. The Ray job's fan-out with 2 workers vs 1 (one task per session), Ray start excluded.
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


def _options(*, thumbnail_check: bool, resize: tuple[int, int] | None) -> IngestOptions:
    rel_threshold = IngestOptions().rel_threshold if thumbnail_check else DEFAULT_REL_THRESHOLD
    return IngestOptions(
        rel_threshold=rel_threshold,
        thumbnail_check=thumbnail_check,
        resize=resize,
        jpeg_quality=JPEG_QUALITY,
        val_fraction=0.0,
    )


def _ingest_all(source: Path, out: Path, options: IngestOptions) -> float:
    start = time.perf_counter()
    for ref in list_sessions("sessions", source):
        frames = list(read_session(ref, jpeg_quality=JPEG_QUALITY))
        ingest_session(frames, source="sessions", root=str(out), options=options)
    return time.perf_counter() - start


def _opencv_loop(files: list[Path]) -> float:
    start = time.perf_counter()
    for path in files:
        image = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
        small = cv2.resize(image, RESIZE, interpolation=cv2.INTER_AREA)
        cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    return time.perf_counter() - start


def _ingest_task(location: str, name: str, out: str, options: IngestOptions) -> int:
    cv2.setNumThreads(1)  # one core per worker, as in the single-process rows
    frames = list(read_session(SessionRef("sessions", name, location), jpeg_quality=JPEG_QUALITY))
    return len(ingest_session(frames, source="sessions", root=out, options=options).rows)


def _fan_out(source: Path, out: Path, cpus_per_task: int, options: IngestOptions) -> float:
    task = ray.remote(num_cpus=cpus_per_task)(_ingest_task)
    refs = list_sessions("sessions", source)
    start = time.perf_counter()
    ray.get([task.remote(r.location, r.name, str(out), options) for r in refs])
    return time.perf_counter() - start


def benchmark_ingest(quick: bool) -> str:
    sessions, frames = (2, 20) if quick else (4, 40)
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

        start = time.perf_counter()
        subprocess.run(["tar", "cf", str(root / "all.tar"), "-C", str(root), "src"], check=True)
        t_tar = time.perf_counter() - start
        t_pass_thumb = _ingest_all(
            root / "src", root / "o1", _options(thumbnail_check=True, resize=None)
        )
        t_pass_payload = _ingest_all(
            root / "src", root / "o2", _options(thumbnail_check=False, resize=None)
        )
        t_cv = _opencv_loop(files)
        t_resize = _ingest_all(
            root / "src", root / "o3", _options(thumbnail_check=True, resize=RESIZE)
        )

        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            resize_options = _options(thumbnail_check=True, resize=RESIZE)
            _fan_out(root / "src", root / "warm", 1, resize_options)  # workers started, warm
            t_one = _fan_out(root / "src", root / "w1", 2, resize_options)  # 1 task at a time
            t_two = _fan_out(root / "src", root / "w2", 1, resize_options)  # 2 at a time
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
        f"{n} frames ({sessions} sessions x {frames}) at {SIZE[0]}x{SIZE[1]}, "
        f"{num_bytes / n / 1024:.0f} KiB per JPEG; single process on one core unless "
        "stated.",
        "",
        "| what | seconds | frames/s | ratio (vs its reference) |",
        "|---|---|---|---|",
    ]
    for name, seconds, ratio in rows:
        shown = "" if ratio is None else f"{ratio:.2f}x"
        lines.append(f"| {name} | {seconds:.3f} | {n / seconds:.0f} | {shown} |")
    checks = [
        ("pass-through (default dedup) vs tar", t_tar / t_pass_thumb, TARGETS["tar"]),
        ("resize vs OpenCV loop", t_cv / t_resize, TARGETS["opencv"]),
        ("2 workers vs 1", t_one / t_two, TARGETS["workers"]),
    ]
    lines.append("")
    for name, ratio, target in checks:
        verdict = "met" if ratio >= target else "NOT met"
        lines.append(f"- {name}: {ratio:.2f}x, target >= {target}x: {verdict}")
    return "\n".join(lines)
