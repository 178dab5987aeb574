"""An ingest as one finished mlflow run: its parameters, counts, summary and manifest.

Training runs find the ingest that wrote their shards by its digest
(``pipeline.tracking.find_ingest_run``), which links each model to its data.
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pyarrow.fs as pafs

from pipeline.tracking import RUN_FAILED, RUN_FINISHED, Tracker
from pipeline.tracking_store import _component

SUMMARY_FILE = "summary.json"  # ingest.manifest.SUMMARY_FILE (pipeline may not import it)
INGEST_COUNTS = ("frames", "kept", "redundant", "rejected", "samples")


def ingest_metrics(summary: Mapping[str, Any]) -> dict[str, float]:
    """Counts, the overall keep ratio, ``keep_ratio/<session>`` and ``samples/<split>``."""
    metrics = {name: float(summary[name]) for name in INGEST_COUNTS}
    usable = summary["frames"] - summary["rejected"]
    # Same definition as the per-session ratio in ingest.manifest: kept / non-rejected.
    metrics["keep_ratio"] = summary["kept"] / usable if usable else 0.0
    for group, values in (
        ("keep_ratio", {name: s["keep_ratio"] for name, s in summary["sessions"].items()}),
        ("samples", summary.get("samples_per_split", {})),
    ):
        for name, value in values.items():
            key = f"{group}/{_component(name)}"
            if key in metrics:  # two names that sanitise alike: keep both apart
                key = f"{key}-{len(metrics)}"
            metrics[key] = float(value)
    return metrics


def _join(root: str, name: str) -> str:
    return f"{root.rstrip('/')}/{name}"


def _copy_local(location: str, folder: Path) -> Path:
    """Copy a file named by a local path or a pyarrow.fs URI into ``folder``."""
    fs, path = pafs.FileSystem.from_uri(location)
    target = folder / Path(path).name
    with fs.open_input_stream(path) as source, target.open("wb") as sink:
        sink.write(source.read())
    return target


def log_ingest_run(
    summary: dict[str, Any],
    manifest_path_or_uri: str,
    out: str,
    *,
    uri: str,
    experiment: str = "ingest",
) -> str:
    """Log one ingest as a finished run; return its id.

    Params: ``summary["parameters"]`` flattened. Metrics: see :func:`ingest_metrics`. Tags:
    ``dataset_digest``, ``schema_version``, ``shards_root``. Artifacts: ``summary.json`` (read
    from ``out``) and the manifest, local paths or URIs alike (read through ``pyarrow.fs``).
    Input dataset: ``out`` with the digest.
    """
    tracker = Tracker(uri)
    digest = summary["digest"]
    tracker.start(
        experiment,
        run_name=f"ingest-{digest[:12]}",
        tags={
            "dataset_digest": digest,
            "schema_version": summary["schema_version"],
            "shards_root": out,
        },
    )
    try:
        tracker.log_params(summary["parameters"])
        tracker.log_metrics(ingest_metrics(summary), step=0)
        with tempfile.TemporaryDirectory(prefix="ingest-artifacts-") as folder:
            for location in (_join(out, SUMMARY_FILE), manifest_path_or_uri):
                tracker.log_artifact(_copy_local(location, Path(folder)))
        tracker.log_dataset(out, name=Path(out.rstrip("/")).name or out, digest=digest)
    except BaseException:
        tracker.end(RUN_FAILED)
        raise
    run_id = tracker._run()
    tracker.end(RUN_FINISHED)
    return run_id
