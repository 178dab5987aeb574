"""Per-session records (for resume), the merged Parquet manifest and the JSON summary.

A finished unit (a session, or one chunk of a long one: ``ingest.sources.chunk_session``)
leaves ``_sessions/<unit>.json`` (its manifest rows and shard list), written after its shards
and renamed into place, so its presence means the unit is complete: a rerun skips it. The
driver merges all unit records into ``manifest.parquet`` (one row per input frame, in session
and frame order) and ``summary.json`` (counts and keep ratio per session over all its
chunks, shard list with sample counts, a content digest), which training reads to size its
epochs.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ingest.schema import FATE_KEPT, FATE_REDUNDANT, FATE_REJECTED, MANIFEST_SCHEMA, SCHEMA_VERSION
from ingest.session import SessionResult
from ingest.shards import TMP_SUFFIX, resolve_root, safe_file_stem

SESSIONS_DIR = "_sessions"
MANIFEST_FILE = "manifest.parquet"
SUMMARY_FILE = "summary.json"


def session_record_path(unit: str) -> str:
    return f"{SESSIONS_DIR}/{safe_file_stem(unit)}.json"


def _write_atomic(root: str, relative: str, data: bytes) -> None:
    fs, base = resolve_root(root)
    final = f"{base}/{relative}"
    fs.create_dir(final.rsplit("/", 1)[0], recursive=True)
    with fs.open_output_stream(final + TMP_SUFFIX) as stream:
        stream.write(data)
    fs.move(final + TMP_SUFFIX, final)


def _read(root: str, relative: str) -> bytes | None:
    fs, base = resolve_root(root)
    path = f"{base}/{relative}"
    if fs.get_file_info(path).type != pa.fs.FileType.File:
        return None
    with fs.open_input_stream(path) as stream:
        return stream.read()


def session_to_record(result: SessionResult) -> dict[str, Any]:
    return {
        "session": result.session,
        "chunk": result.chunk,
        "split": result.split,
        "rows": result.rows,
        "shards": [
            {
                "name": s.name,
                "num_samples": s.num_samples,
                "num_bytes": s.num_bytes,
                "digest": s.digest,
            }
            for s in result.shards
        ],
    }


def save_session_record(root: str, result: SessionResult) -> None:
    """Mark a session complete (after its shards are in place)."""
    record = session_to_record(result)
    _write_atomic(
        root, session_record_path(result.unit), json.dumps(record, sort_keys=True).encode()
    )


def load_session_record(root: str, unit: str) -> dict[str, Any] | None:
    """The record of a completed unit (``SessionRef.unit``), or None if it has not completed."""
    data = _read(root, session_record_path(unit))
    return None if data is None else json.loads(data)


def _order(record: dict[str, Any]) -> tuple[str, int]:
    """Session, then chunk (records written before chunking have no chunk field)."""
    chunk = record.get("chunk")
    return record["session"], -1 if chunk is None else chunk


def dataset_digest(records: Sequence[dict[str, Any]]) -> str:
    """sha256 over every shard's name and digest and every manifest row, in unit order."""
    digest = hashlib.sha256()
    for record in sorted(records, key=_order):
        digest.update(json.dumps(record, sort_keys=True).encode())
    return digest.hexdigest()


def write_manifest_and_summary(
    root: str, records: Sequence[dict[str, Any]], parameters: dict[str, Any]
) -> dict[str, Any]:
    """Merge session records into ``manifest.parquet`` and ``summary.json``; return the summary."""
    ordered = sorted(records, key=_order)
    rows = [row for record in ordered for row in record["rows"]]
    table = pa.Table.from_pylist(rows, schema=MANIFEST_SCHEMA)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    _write_atomic(root, MANIFEST_FILE, sink.getvalue().to_pybytes())

    units: dict[str, list[dict[str, Any]]] = {}
    for record in ordered:
        units.setdefault(record["session"], []).append(record)
    sessions = {}
    for session, parts in units.items():
        session_rows = [row for record in parts for row in record["rows"]]
        fates = [row["fate"] for row in session_rows]
        usable = sum(f != FATE_REJECTED for f in fates)
        reasons: dict[str, int] = {}
        for row in session_rows:
            if row["fate"] == FATE_REJECTED:
                reasons[row["reason"]] = reasons.get(row["reason"], 0) + 1
        sessions[session] = {
            "split": parts[0]["split"],  # whole sessions are split, chunks follow
            "chunks": len(parts),
            "frames": len(fates),
            "kept": fates.count(FATE_KEPT),
            "redundant": fates.count(FATE_REDUNDANT),
            "rejected": fates.count(FATE_REJECTED),
            "rejected_reasons": reasons,
            "keep_ratio": fates.count(FATE_KEPT) / usable if usable else 0.0,
            "samples": sum(s["num_samples"] for record in parts for s in record["shards"]),
        }
    shards = [dict(s, split=r["split"]) for r in ordered for s in r["shards"]]
    splits = {
        split: sum(s["num_samples"] for s in shards if s["split"] == split)
        for split in sorted({s["split"] for s in shards})
    }
    summary = {
        "schema_version": SCHEMA_VERSION,
        "parameters": parameters,
        "frames": len(rows),
        "kept": sum(s["kept"] for s in sessions.values()),
        "redundant": sum(s["redundant"] for s in sessions.values()),
        "rejected": sum(s["rejected"] for s in sessions.values()),
        "samples": sum(splits.values()),
        "samples_per_split": splits,
        "sessions": sessions,
        "shards": shards,
        "digest": dataset_digest(ordered),
    }
    _write_atomic(root, SUMMARY_FILE, json.dumps(summary, indent=1, sort_keys=True).encode())
    return summary
