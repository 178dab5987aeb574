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
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ingest.schema import FATE_KEPT, FATE_REDUNDANT, FATE_REJECTED, MANIFEST_SCHEMA, SCHEMA_VERSION
from ingest.session import SessionResult
from ingest.shards import atomic_output, resolve_root, safe_file_stem

SESSIONS_DIR = "_sessions"
MANIFEST_FILE = "manifest.parquet"
SUMMARY_FILE = "summary.json"


def session_record_path(unit: str) -> str:
    return f"{SESSIONS_DIR}/{safe_file_stem(unit)}.json"


def _write_atomic(root: str, relative: str, data: bytes) -> None:
    fs, base = resolve_root(root)
    final = f"{base}/{relative}"
    fs.create_dir(final.rsplit("/", 1)[0], recursive=True)
    with atomic_output(fs, final) as stream:
        stream.write(data)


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


class _SessionTally:
    """Counts of one session over its units (chunks), built one record at a time."""

    def __init__(self, split: str) -> None:
        self.split, self.chunks, self.samples = split, 0, 0
        self.fates = {FATE_KEPT: 0, FATE_REDUNDANT: 0, FATE_REJECTED: 0}
        self.reasons: dict[str, int] = {}

    def add(self, record: dict[str, Any]) -> None:
        self.chunks += 1
        self.samples += sum(s["num_samples"] for s in record["shards"])
        for row in record["rows"]:
            self.fates[row["fate"]] += 1
            if row["fate"] == FATE_REJECTED:
                self.reasons[row["reason"]] = self.reasons.get(row["reason"], 0) + 1

    def summary(self) -> dict[str, Any]:
        usable = self.fates[FATE_KEPT] + self.fates[FATE_REDUNDANT]
        return {
            "split": self.split,  # whole sessions are split, their chunks follow
            "chunks": self.chunks,
            "frames": sum(self.fates.values()),
            "kept": self.fates[FATE_KEPT],
            "redundant": self.fates[FATE_REDUNDANT],
            "rejected": self.fates[FATE_REJECTED],
            "rejected_reasons": self.reasons,
            "keep_ratio": self.fates[FATE_KEPT] / usable if usable else 0.0,
            "samples": self.samples,
        }


def write_manifest_and_summary(
    root: str, records: Iterable[dict[str, Any]], parameters: dict[str, Any]
) -> dict[str, Any]:
    """Merge unit records into ``manifest.parquet`` and ``summary.json``; return the summary.

    ``records`` is consumed one at a time (pass a generator that reads them from disk with
    ``iter_records``), so the merge holds one unit's rows, not the dataset's: a million-frame
    ingest merges in flat memory. Records are sorted by (session, chunk) first if they arrive
    as a list; a generator must yield them in that order. The digest is sha256 over every
    record (manifest rows and shard names and digests) in that order.
    """
    if isinstance(records, Sequence):
        records = sorted(records, key=_order)
    fs, base = resolve_root(root)
    fs.create_dir(base, recursive=True)
    digest = hashlib.sha256()
    sessions: dict[str, _SessionTally] = {}
    shards: list[dict[str, Any]] = []
    last: tuple[str, int] | None = None
    with atomic_output(fs, f"{base}/{MANIFEST_FILE}") as stream:
        writer = pq.ParquetWriter(stream, MANIFEST_SCHEMA)
        for record in records:
            if last is not None and _order(record) <= last:
                raise ValueError(f"records out of (session, chunk) order at {_order(record)}")
            last = _order(record)
            writer.write_table(pa.Table.from_pylist(record["rows"], schema=MANIFEST_SCHEMA))
            digest.update(json.dumps(record, sort_keys=True).encode())
            sessions.setdefault(record["session"], _SessionTally(record["split"])).add(record)
            shards.extend(dict(s, split=record["split"]) for s in record["shards"])
        writer.close()
    per_session = {name: tally.summary() for name, tally in sessions.items()}
    splits = {
        split: sum(s["num_samples"] for s in shards if s["split"] == split)
        for split in sorted({s["split"] for s in shards})
    }
    summary = {
        "schema_version": SCHEMA_VERSION,
        "parameters": parameters,
        "frames": sum(s["frames"] for s in per_session.values()),
        "kept": sum(s["kept"] for s in per_session.values()),
        "redundant": sum(s["redundant"] for s in per_session.values()),
        "rejected": sum(s["rejected"] for s in per_session.values()),
        "samples": sum(splits.values()),
        "samples_per_split": splits,
        "sessions": per_session,
        "shards": shards,
        "digest": digest.hexdigest(),
    }
    _write_atomic(root, SUMMARY_FILE, json.dumps(summary, indent=1, sort_keys=True).encode())
    return summary


def iter_records(root: str, units: Iterable[str]) -> Iterator[dict[str, Any]]:
    """The records of completed ``units``, read from ``root`` one at a time, in (session,
    chunk) order (``units`` as ``SessionRef.unit`` names of ``plan_units``).

    Raises:
        ValueError: a unit without a record (not completed).
    """
    for unit in units:
        record = load_session_record(root, unit)
        if record is None:
            raise ValueError(f"{root}: unit {unit} has no record in {SESSIONS_DIR}/")
        yield record
