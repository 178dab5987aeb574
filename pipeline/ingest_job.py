"""The ingest job behind ``jobs/ingest.py``: checks, one Ray task per unit, merge, report.

Order of work, so that a user's mistake costs seconds and leaves nothing behind: arguments
(ranges), the input folder and its sessions, the output folder (writable, and holding no
other ingest: ``ingest.provenance``), then the tracking store, then Ray. A user error at any
point is one line ``ingest: error: ...`` and exit 2; an error inside a Ray task that is a
user error (a corrupt ground-truth file, ``SourceError``) is unwrapped to that line too.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ingest.dedup import DEFAULT_REL_THRESHOLD
from ingest.images import parse_size
from ingest.manifest import (
    MANIFEST_FILE,
    iter_records,
    load_session_record,
    write_manifest_and_summary,
)
from ingest.provenance import StaleOutputError, claim_output, ingest_key
from ingest.records import SessionRef
from ingest.run import ingest_unit
from ingest.session import IngestOptions
from ingest.shards import resolve_root
from ingest.sources import SOURCES, SourceError, check_chunk_frames, list_sessions, plan_units
from pipeline import cli
from pipeline.cli import at_least, share

DEFAULTS = IngestOptions()
DEDUP_RULES = ("payload", "thumbnail")
EXIT_REJECTIONS = 3  # --strict and some frame was rejected
TASK_RETRIES = 3
FILES_SHOWN_PER_REASON = 3


def _ingest_one(ref: SessionRef, out: str, options: IngestOptions) -> int:
    """Ray task body: ``ingest_unit``; returns the unit's frame count. The record stays on disk
    (the driver merges from there, one at a time)."""
    return len(ingest_unit(ref, out, options).rows)


def _parse_size(text: str) -> tuple[int, int]:
    try:
        return parse_size(text)
    except ValueError as error:  # argparse shows ArgumentTypeError messages verbatim
        raise argparse.ArgumentTypeError(str(error)) from None


def _strides(text: str) -> tuple[int, ...]:
    try:
        strides = tuple(int(part) for part in text.split(","))
        IngestOptions(snippet_strides=strides)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error) if "snippet" in str(error) else
                                         f"{text!r}: give strides like 1,2") from None  # fmt: skip
    return strides


def _absolute(location: str) -> str:
    # A Ray job's working directory is temporary: every path must be absolute.
    return location if "://" in location else str(Path(location).resolve())


def build_parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ingest",
        description=description,
        formatter_class=cli.HelpFormatter,
    )
    p.add_argument(
        "--source", required=True, choices=sorted(SOURCES), help="layout of the input folder"
    )
    p.add_argument("--input", required=True, help="root folder of the source data")
    p.add_argument(
        "--out",
        required=True,
        help="output folder or URI (s3://, gs://, file://); a folder holding another ingest "
        "(other input or options) is refused, see --overwrite",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="remove an earlier ingest's files from --out (its shards, records, manifest, "
        "summary; nothing else) and start afresh",
    )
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
        type=share,
        default=DEFAULTS.thumb_threshold,
        help="changed-pixel fraction of the thumbnail below which a frame is redundant ",
    )
    p.add_argument(
        "--max-gap-s",
        type=float,
        default=DEFAULTS.max_gap_s,
        help="no snippet spans a longer gap in seconds",
    )
    p.add_argument(
        "--resize",
        type=_parse_size,
        default=None,
        help="store at WxH, re-encoded (default: as read)",
    )
    p.add_argument(
        "--jpeg-quality",
        type=at_least(1),
        default=DEFAULTS.jpeg_quality,
        help="1-100, for encoding PNG, video and resized frames",
    )
    p.add_argument(
        "--shard-samples",
        type=at_least(1),
        default=DEFAULTS.max_samples_per_shard,
        help="most samples per shard",
    )
    p.add_argument(
        "--shard-bytes",
        type=at_least(1),
        default=DEFAULTS.max_bytes_per_shard,
        help="most bytes per shard",
    )
    p.add_argument(
        "--val-fraction",
        type=share,
        default=DEFAULTS.val_fraction,
        help="share of whole sessions in the val split",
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
        "each; dedup restarts and no snippet spans a chunk boundary); 0: never ",
    )
    p.add_argument(
        "--snippet-strides",
        type=_strides,
        default=",".join(map(str, DEFAULTS.snippet_strides)),
        metavar="1[,K...]",
        help="strides of the train split's snippets (t-k, t, t+k), in kept frames: '1,2' adds "
        "snippets two kept frames apart, so the first image of a pose pair comes with more "
        "than one step (the val split keeps 1)",
    )
    p.add_argument(
        "--workers",
        type=at_least(1),
        default=os.cpu_count(),
        help="CPUs of the embedded local Ray (all of this machine's by default); ignored with "
        "$RAY_ADDRESS",
    )
    p.add_argument(
        "--strict", action="store_true", help="exit 3 when any frame was rejected (and say why)"
    )
    p.add_argument(
        "--mlflow-uri",
        default=None,
        help="tracking store (default: $MLFLOW_TRACKING_URI, else sqlite under data/mlflow/)",
    )
    p.add_argument("--no-mlflow", action="store_true", help="log no mlflow run")
    p.add_argument("--experiment", default="ingest", help="mlflow experiment of the run")
    return p


def options_from_args(args: argparse.Namespace) -> IngestOptions:
    thumbnail_check = args.dedup == "thumbnail"
    threshold = args.threshold
    if threshold is None:
        threshold = DEFAULTS.rel_threshold if thumbnail_check else DEFAULT_REL_THRESHOLD
    return IngestOptions(
        rel_threshold=threshold,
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
        snippet_strides=args.snippet_strides,
    )


def check_writable(out: str) -> None:
    """Raise ``ValueError`` unless ``out`` is (or can become) a folder this process can write."""
    if "://" in out:
        return  # object stores: checked by the first write, there is no cheap probe
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-test-{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise ValueError(f"--out {out} cannot be written: {error.strerror}") from None


def _task_cause(error: BaseException) -> BaseException:
    """The exception a Ray task raised, unwrapped from Ray's error types."""
    cause = getattr(error, "cause", None)
    return cause if isinstance(cause, BaseException) else error


def run_tasks(todo: Sequence[SessionRef], out: str, options: IngestOptions, workers: int) -> None:
    """One Ray task per unit (retried on worker failure), progress on stderr."""
    import ray  # here: --help and user errors never pay for it

    from pipeline import ray_cluster

    started = ray_cluster.connect(num_cpus=workers)
    try:
        task = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(_ingest_one)
        pending = {task.remote(ref, out, options): ref for ref in todo}
        start, frames = time.perf_counter(), 0
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = pending.pop(done[0])
            try:
                frames += ray.get(done[0])
            except ray.exceptions.RayTaskError as error:
                cause = _task_cause(error)
                if isinstance(cause, SourceError):
                    raise SourceError(str(cause)) from None
                raise
            elapsed = time.perf_counter() - start
            finished = len(todo) - len(pending)
            eta = elapsed / finished * len(pending)
            print(
                f"  [{finished}/{len(todo)}] {ref.unit}: {frames / elapsed:.0f} frames/s, "
                f"ETA {eta:.0f} s",
                file=sys.stderr,
            )
    finally:
        if started or ray.is_initialized():
            ray.shutdown()


def rejection_lines(out: str) -> list[str]:
    """Each rejection reason with its count and the first few files, from the manifest."""
    import pyarrow.parquet as pq

    fs, base = resolve_root(out)
    with fs.open_input_file(f"{base}/{MANIFEST_FILE}") as stream:
        table = pq.read_table(stream, columns=["fate", "reason", "source_path", "detail"])
    by_reason: dict[str, list[dict[str, Any]]] = {}
    for row in table.to_pylist():
        if row["fate"] == "rejected":
            by_reason.setdefault(row["reason"], []).append(row)
    lines = []
    for reason, rows in sorted(by_reason.items(), key=lambda item: -len(item[1])):
        lines.append(f"  {reason}: {len(rows)} frames, e.g.")
        lines += [
            f"    {row['detail'] or row['source_path']}" for row in rows[:FILES_SHOWN_PER_REASON]
        ]
    return lines


def print_summary(summary: dict[str, Any], out: str) -> None:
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
    if summary["rejected"]:
        print(f"rejected frames by reason (all in {out}/{MANIFEST_FILE}, column detail):")
        print("\n".join(rejection_lines(out)))


def fail(message: str) -> int:
    return cli.fail("ingest", message)


def run(args: argparse.Namespace) -> int:
    """The ingest of parsed arguments; returns the exit code (``fail`` for user errors)."""
    try:
        check_chunk_frames(args.chunk_frames)
        options = options_from_args(args)
        out, source_root = _absolute(args.out), _absolute(args.input)
        if not Path(source_root).is_dir():
            kind = "does not exist" if not Path(source_root).exists() else "is not a folder"
            raise SourceError(f"--input {args.input} {kind}")
        refs = list_sessions(args.source, source_root)
        check_writable(out)
        resumed = claim_output(
            out, ingest_key(args.source, source_root, options, refs), overwrite=args.overwrite
        )
    except (ValueError, StaleOutputError) as error:  # SourceError is a ValueError
        return fail(str(error))
    tracking_uri = None
    if not args.no_mlflow:
        # Imported here: Ray workers import this module to unpickle _ingest_one and need no
        # mlflow; --no-mlflow never loads it either.
        from pipeline import ingest_tracking, tracking

        try:
            tracking_uri = tracking.resolve_tracking_uri(args.mlflow_uri)
            # Before Ray starts: an unreachable server fails fast, and a fresh sqlite store is
            # created once here rather than raced by several processes (docs/ecosystem.md #26).
            tracking.init_store(tracking_uri)
        except (ValueError, tracking.TrackingStoreUnreachableError) as error:
            return fail(str(error))

    units = plan_units(refs, options.chunk_frames)
    todo = [unit for unit in units if load_session_record(out, unit.unit) is None]
    chunked = f" in {len(units)} units (chunks of <= {options.chunk_frames} frames)"
    state = f"resuming: {len(units) - len(todo)} already complete" if resumed else "new ingest"
    print(
        f"ingest: {len(refs)} sessions in {source_root}"
        f"{chunked if len(units) > len(refs) else ''}; {state} in {out}",
        file=sys.stderr,
    )
    if todo:
        from pipeline import ray_cluster

        try:
            run_tasks(todo, out, options, args.workers)
        except (SourceError, ray_cluster.RayConnectionError) as error:
            return fail(str(error))

    parameters = {"source": args.source, "input": source_root, **vars(options)}
    records = iter_records(out, [unit.unit for unit in units])  # read one at a time
    summary = write_manifest_and_summary(out, records, parameters)
    print_summary(summary, out)
    if not summary["samples_per_split"].get("val"):
        print(
            f"ingest: warning: the val split is empty ({len(refs)} sessions, --val-fraction "
            f"{options.val_fraction}), so training runs no validation; name held-out sessions "
            "with --val-sessions",
            file=sys.stderr,
        )
    if tracking_uri is not None:
        run_id = ingest_tracking.log_ingest_run(
            summary,
            f"{out.rstrip('/')}/{MANIFEST_FILE}",
            out,
            uri=tracking_uri,
            experiment=args.experiment,
        )
        print(f"mlflow: run {run_id} in experiment {args.experiment!r} at {tracking_uri}")
        print(f"dashboard: {tracking.dashboard_command(tracking_uri)}")
    if args.strict and summary["rejected"]:
        print(
            f"ingest: --strict: {summary['rejected']} of {summary['frames']} frames were "
            f"rejected (reasons above); exit {EXIT_REJECTIONS}",
            file=sys.stderr,
        )
        return EXIT_REJECTIONS
    return 0


def main(description: str, argv: list[str] | None = None) -> int:
    return run(build_parser(description).parse_args(argv))
