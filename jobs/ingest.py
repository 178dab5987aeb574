"""Ingest driving footage into webdataset shards, a Parquet manifest and a JSON summary.

    python jobs/ingest.py --source sessions --input DIR --out DIR [--dedup thumbnail] ...
    ray job submit --working-dir . -- python jobs/ingest.py --source ... --out /abs/path

One Ray task per session, or per chunk of ``--chunk-frames`` frames of a longer one (retried on
worker failure). A unit whose record exists in ``OUT/_sessions/`` is complete and skipped, so
rerunning a killed or finished job resumes and ends with the same shards and manifest.
Without ``RAY_ADDRESS`` an embedded local Ray starts. ``--strict`` exits non-zero when any
frame was rejected.

The finished ingest is logged as an mlflow run (params, counts and keep ratios, the dataset
digest, summary and manifest as artifacts) in experiment ``--experiment`` of ``--mlflow-uri``
(default ``$MLFLOW_TRACKING_URI``, else a sqlite store under ``data/mlflow/``); ``--no-mlflow``
skips it.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):
    # Run as `python jobs/NAME.py`: the repository root replaces jobs/ on sys.path, where
    # jobs/ingest.py would shadow the ingest package (see jobs/_bootstrap.py).
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from jobs._bootstrap import prepare_process

prepare_process()  # before anything imports ray

import argparse
import os
import time

import ray

from ingest.dedup import DEFAULT_REL_THRESHOLD
from ingest.images import parse_size
from ingest.manifest import (
    MANIFEST_FILE,
    iter_records,
    load_session_record,
    write_manifest_and_summary,
)
from ingest.records import SessionRef
from ingest.run import ingest_unit
from ingest.session import IngestOptions
from ingest.sources import SOURCES, check_chunk_frames, list_sessions, plan_units

DEFAULTS = IngestOptions()
DEDUP_RULES = ("payload", "thumbnail")
EXIT_REJECTIONS = 3  # --strict and some frame was rejected
TASK_RETRIES = 3


def _ingest_one(ref: SessionRef, out: str, options: IngestOptions) -> int:
    """Ray task body: ``ingest_unit``; returns the unit's frame count. The record stays on disk
    (the driver merges from there, one at a time)."""
    return len(ingest_unit(ref, out, options).rows)


def _parse_size(text: str) -> tuple[int, int]:
    try:
        return parse_size(text)
    except ValueError as error:  # argparse shows ArgumentTypeError messages verbatim
        raise argparse.ArgumentTypeError(str(error)) from None


def _absolute(location: str) -> str:
    # A Ray job's working directory is temporary: every path must be absolute.
    return location if "://" in location else str(Path(location).resolve())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="ingest", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--source", required=True, choices=sorted(SOURCES))
    p.add_argument("--input", required=True, help="root folder of the source data")
    p.add_argument("--out", required=True, help="output folder or URI (s3://, gs://, file://)")
    p.add_argument(
        "--dedup",
        choices=DEDUP_RULES,
        default="thumbnail",
        help="'payload': the paper's rule alone (judged without decoding); 'thumbnail' "
        "(default): payload pre-filter AND an unchanged 1/8-scale thumbnail, which the "
        "calibration in BENCHMARKS.md found far more accurate on noisy footage",
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="relative JPEG payload-size difference below which a frame may be redundant "
        f"(default {DEFAULT_REL_THRESHOLD} for --dedup payload, "
        f"{DEFAULTS.rel_threshold} as the thumbnail rule's pre-filter)",
    )
    p.add_argument(
        "--thumb-threshold",
        type=float,
        default=DEFAULTS.thumb_threshold,
        help="changed-pixel fraction of the thumbnail below which a frame is redundant",
    )
    p.add_argument(
        "--max-gap-s",
        type=float,
        default=DEFAULTS.max_gap_s,
        help="no snippet spans a longer gap (seconds)",
    )
    p.add_argument("--resize", type=_parse_size, default=None, help="store at WxH (re-encode)")
    p.add_argument(
        "--jpeg-quality",
        type=int,
        default=DEFAULTS.jpeg_quality,
        help="for encoding PNG/video/resized",
    )
    p.add_argument("--shard-samples", type=int, default=DEFAULTS.max_samples_per_shard)
    p.add_argument("--shard-bytes", type=int, default=DEFAULTS.max_bytes_per_shard)
    p.add_argument(
        "--val-fraction", type=float, default=DEFAULTS.val_fraction, help="share of whole sessions"
    )
    p.add_argument(
        "--val-sessions",
        default="",
        help="comma-separated session names always put in the val split (held-out drives)",
    )
    p.add_argument(
        "--chunk-frames",
        type=int,
        default=DEFAULTS.chunk_frames,
        help="ingest sessions longer than this in chunks of about this many frames (one task "
        "each; dedup restarts and no snippet spans a chunk boundary); 0: never",
    )
    p.add_argument("--workers", type=int, default=os.cpu_count(), help="local Ray CPUs")
    p.add_argument("--strict", action="store_true", help="exit non-zero on any rejection")
    p.add_argument(
        "--mlflow-uri",
        default=None,
        help="tracking store (default: $MLFLOW_TRACKING_URI, else sqlite under data/mlflow/)",
    )
    p.add_argument("--no-mlflow", action="store_true", help="log no mlflow run")
    p.add_argument("--experiment", default="ingest", help="mlflow experiment of the run")
    args = p.parse_args(argv)
    try:
        check_chunk_frames(args.chunk_frames)
    except ValueError as error:
        p.error(str(error))
    tracking_uri = None
    if not args.no_mlflow:
        # Imported here, not at the top: Ray workers import this module to unpickle
        # _ingest_one and need no mlflow; --no-mlflow never loads it either.
        from pipeline import tracking

        try:
            tracking_uri = tracking.resolve_tracking_uri(args.mlflow_uri)
            # Before Ray starts: an unreachable server fails fast, and a fresh sqlite store is
            # created once here rather than raced by several processes (docs/ecosystem.md #26).
            tracking.init_store(tracking_uri)
        except (ValueError, tracking.TrackingStoreUnreachableError) as error:
            p.error(str(error))
    out, source_root = _absolute(args.out), _absolute(args.input)
    thumbnail_check = args.dedup == "thumbnail"
    if args.threshold is None:
        args.threshold = DEFAULTS.rel_threshold if thumbnail_check else DEFAULT_REL_THRESHOLD
    options = IngestOptions(
        rel_threshold=args.threshold,
        thumbnail_check=thumbnail_check,
        thumb_threshold=args.thumb_threshold,
        max_gap_s=args.max_gap_s,
        resize=args.resize,
        jpeg_quality=args.jpeg_quality,
        max_samples_per_shard=args.shard_samples,
        max_bytes_per_shard=args.shard_bytes,
        val_fraction=args.val_fraction,
        val_sessions=tuple(name for name in args.val_sessions.split(",") if name),
        chunk_frames=args.chunk_frames,
    )
    refs = list_sessions(args.source, source_root)
    units = plan_units(refs, options.chunk_frames)
    todo = [unit for unit in units if load_session_record(out, unit.unit) is None]
    chunked = f" in {len(units)} units (chunks of <= {options.chunk_frames} frames)"
    print(
        f"ingest: {len(refs)} sessions in {source_root}"
        f"{chunked if len(units) > len(refs) else ''}, {len(units) - len(todo)} "
        f"already complete in {out}",
        file=sys.stderr,
    )

    if todo:
        from pipeline import ray_cluster

        try:
            ray_cluster.connect(num_cpus=args.workers)
        except ray_cluster.RayConnectionError as error:
            p.error(str(error))
        task = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(_ingest_one)
        pending = {task.remote(ref, out, options): ref for ref in todo}
        start, frames = time.perf_counter(), 0
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = pending.pop(done[0])
            frames += ray.get(done[0])
            elapsed = time.perf_counter() - start
            finished = len(todo) - len(pending)
            eta = elapsed / finished * len(pending)
            print(
                f"  [{finished}/{len(todo)}] {ref.unit}: {frames / elapsed:.0f} frames/s, "
                f"ETA {eta:.0f} s",
                file=sys.stderr,
            )
        ray.shutdown()

    parameters = {"source": args.source, "input": source_root, **vars(options)}
    records = iter_records(out, [unit.unit for unit in units])  # read one at a time
    summary = write_manifest_and_summary(out, records, parameters)
    print(
        f"{'session':<32} {'split':<6} {'frames':>7} {'kept':>6} {'redund.':>7} "
        f"{'reject.':>7} {'samples':>7}"
    )
    for name, s in summary["sessions"].items():
        print(
            f"{name:<32} {s['split']:<6} {s['frames']:>7} {s['kept']:>6} {s['redundant']:>7} "
            f"{s['rejected']:>7} {s['samples']:>7}"
        )
    print(
        f"total: {summary['frames']} frames, {summary['kept']} kept, {summary['redundant']} "
        f"redundant, {summary['rejected']} rejected, {summary['samples']} samples; "
        f"digest {summary['digest'][:16]}; manifest and summary in {out}"
    )
    if tracking_uri is not None:
        run_id = tracking.log_ingest_run(
            summary,
            f"{out.rstrip('/')}/{MANIFEST_FILE}",
            out,
            uri=tracking_uri,
            experiment=args.experiment,
        )
        print(f"mlflow: run {run_id} in experiment {args.experiment!r} at {tracking_uri}")
        print(f"dashboard: {tracking.dashboard_command(tracking_uri)}")
    return EXIT_REJECTIONS if args.strict and summary["rejected"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
