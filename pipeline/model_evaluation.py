"""``jobs/evaluate.py --run``: a trained model over sequences with ground truth.

Writes, per sequence, into ``--out/<sequence>/``: ``trajectory_kitti.txt``,
``trajectory_tum.txt``, ``metrics.json`` (the flat metrics plus the full odometry report of
each alignment), ``odometry.png`` (top-down trajectory against GT and per-length drift, snippet
scaled) and, with GT depth, ``depth_samples.png``; ``--out/table.txt`` holds the printed table.
The same files and metrics (``<sequence>/<metric>``) are logged to a run in experiment
``evaluate``, tagged with the model's run, which is tagged back (``evaluated_by``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ingest.records import FrameRecord, SessionRef
from ingest.sources import list_sessions, read_session
from pipeline import tracking
from pipeline.evaluation import EvalFrame, SequenceEvaluation, evaluate_sequence, format_table
from pipeline.inference import load_model, resolve_checkpoint
from pipeline.trajectory import format_kitti, format_tum
from pipeline.validation import colorize

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO_ROOT / "data" / "eval"
EXPERIMENT = "evaluate"
EXIT_BAD_INPUT = 2
JPEG_QUALITY = 95  # PNG frames are JPEG-encoded as ingest stores them


def sequence_refs(source: str, root: str, names: list[str]) -> list[SessionRef]:
    """The adapter's sessions named ``names`` (all when empty), in the order asked for.

    Raises:
        ValueError: a name that the source does not have (listing the ones it has).
    """
    refs = {ref.name: ref for ref in list_sessions(source, root)}
    missing = [name for name in names if name not in refs]
    if missing:
        raise ValueError(f"{root} has no {source} sequence(s) {missing}; it has {sorted(refs)}")
    return [refs[name] for name in names] if names else list(refs.values())


def eval_frame(record: FrameRecord) -> EvalFrame:
    """A source frame as evaluation takes it; a rejected or GT-less frame is an error."""
    if record.rejected is not None:
        raise ValueError(f"{record.source_path}: {record.detail or record.rejected}")
    if record.pose is None:
        raise ValueError(f"{record.source_path}: no ground-truth pose, so nothing to score")
    return EvalFrame(record.jpeg, record.pose, record.timestamp_s, record.depth)


def _progress(name: str) -> Callable[[int], None]:
    def report(done: int) -> None:
        print(f"\r  {name}: {done} frames", end="", file=sys.stderr, flush=True)

    return report


def write_sequence(result: SequenceEvaluation, folder: Path) -> list[Path]:
    """The sequence's files (see the module docstring); returns their paths."""
    from pipeline.plots import plot_odometry  # matplotlib only here

    folder.mkdir(parents=True, exist_ok=True)
    kitti, tum = folder / "trajectory_kitti.txt", folder / "trajectory_tum.txt"
    kitti.write_text(format_kitti(result.est))
    tum.write_text(format_tum(result.est, result.timestamps))
    payload = {
        "sequence": result.name,
        **result.metrics(),
        "depth_images": result.depth_images,
        "reports": {key: report.to_dict() for key, report in result.reports.items()},
    }
    metrics = folder / "metrics.json"
    metrics.write_text(json.dumps(payload, indent=2, default=float) + "\n")
    plot = folder / "odometry.png"
    plot_odometry(result.reports["snippet"], plot, title=f"sequence {result.name}")
    paths = [kitti, tum, metrics, plot]
    if result.depth_samples:
        import cv2

        rows = [
            np.concatenate([(image * 255).astype(np.uint8), colorize(1.0 / predicted)], axis=1)
            for image, predicted, _ in result.depth_samples
        ]
        samples = folder / "depth_samples.png"
        cv2.imwrite(str(samples), cv2.cvtColor(np.concatenate(rows), cv2.COLOR_RGB2BGR))
        paths.append(samples)
    return paths


def evaluate_run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    if args.kitti_odometry is not None:
        source, root = "kitti-odometry", args.kitti_odometry
    elif args.source is not None and args.input is not None:
        source, root = args.source, args.input
    else:
        parser.error("--run needs --kitti-odometry DIR (or --source NAME --input DIR)")
    uri = None
    if not args.no_mlflow:
        try:
            uri = tracking.resolve_tracking_uri(args.mlflow_uri)
            tracking.init_store(uri)
        except (ValueError, tracking.TrackingStoreUnreachableError) as error:
            parser.error(str(error))
    with tempfile.TemporaryDirectory(prefix="evaluate-") as tmp:
        try:
            checkpoint = resolve_checkpoint(args.run, uri=uri, download_to=Path(tmp))
            model, cfg = load_model(checkpoint.path, averaged=not args.trained_weights)
            refs = sequence_refs(source, str(root), args.sequences)
        except ValueError as error:
            print(f"evaluate: error: {error}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(
            f"evaluate: {args.run} ({cfg.preset} preset, {cfg.data.width}x{cfg.data.height}) "
            f"on {len(refs)} {source} sequence(s) in {root}",
            file=sys.stderr,
        )
        results = []
        for ref in refs:
            try:
                results.append(
                    evaluate_sequence(
                        model,
                        cfg,
                        ref.name,
                        map(eval_frame, read_session(ref, jpeg_quality=JPEG_QUALITY)),
                        batch_size=args.batch,
                        depth_crop=args.depth_crop,
                        on_progress=_progress(ref.name),
                        mirror_average=args.mirror_average,
                        static_pairs=args.static_pairs,
                        stride_pairs=args.stride_pairs,
                    )
                )
            except ValueError as error:
                print(f"\nevaluate: error: sequence {ref.name}: {error}", file=sys.stderr)
                return EXIT_BAD_INPUT
            print(file=sys.stderr)
    table = format_table(results)
    print(table)
    run_name = Path(args.run).name if Path(args.run).exists() else args.run
    out = (args.out or DEFAULT_OUT / run_name).resolve()
    files = {r.name: write_sequence(r, out / r.name) for r in results}
    (out / "table.txt").write_text(table + "\n")
    print(f"\nfiles written to {out}")
    if uri is not None:
        _log(uri, args, checkpoint, results, files, out / "table.txt", source, str(root))
    return 0


def _log(uri, args, checkpoint, results, files, table, source: str, root: str) -> None:
    tracker = tracking.Tracker(uri)
    tags = {"source": source, "input": root, "checkpoint": checkpoint.path}
    if checkpoint.run is not None:
        tags["model_run_id"] = checkpoint.run["run_id"]
        tags["model_experiment"] = checkpoint.run["experiment_name"]
    run_id = tracker.start(EXPERIMENT, run_name=f"eval-{Path(args.run).name[:24]}", tags=tags)
    try:
        tracker.log_params(
            {
                "sequences": [r.name for r in results],
                "depth_crop": args.depth_crop,
                "mirror_average": args.mirror_average,
                "static_pairs": args.static_pairs,
                "stride_pairs": args.stride_pairs,
                "trained_weights": args.trained_weights,
            }
        )
        for result in results:
            tracker.log_metrics(
                {f"{result.name}/{key}": value for key, value in result.metrics().items()}, step=0
            )
            for path in files[result.name]:
                tracker.log_artifact(path, result.name)
        tracker.log_artifact(table)
    except BaseException:
        tracker.end(tracking.RUN_FAILED)
        raise
    tracker.end()
    if checkpoint.run is not None:
        tracking.set_run_tags(uri, checkpoint.run["run_id"], {"evaluated_by": run_id})
    print(f"mlflow: evaluation run {run_id} in {EXPERIMENT!r}")
    print(f"dashboard: {tracking.dashboard_command(uri)}")
