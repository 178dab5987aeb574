"""What produced an ingest's output folder, so that a rerun resumes only its own work.

An ingest writes ``OUT/_ingest.json`` before any unit: the source, the input root, every
option that changes the output bytes (all of ``IngestOptions``) and a cheap fingerprint of
each session's input files (how many, their bytes, the newest modification time). A rerun
with the same key resumes: units with a record in ``_sessions/`` are skipped, and the output
ends byte-identical to an uninterrupted run. A rerun with any other key (another input,
another option, an input whose files changed, sessions added or removed) is refused with
one line saying what the folder holds, what differs and what to do: a new ``--out``, or
``--overwrite``, which removes exactly the old ingest's files (``remove_ingest``) first.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow.fs as pafs

from ingest.records import SessionRef
from ingest.session import IngestOptions
from ingest.shards import resolve_root

PROVENANCE_FILE = "_ingest.json"
PROVENANCE_VERSION = 1
# What an ingest writes into its folder (ingest.manifest, ingest.shards): removed by
# --overwrite, and the sign that a folder without a provenance file holds an ingest.
INGEST_FILES = ("manifest.parquet", "summary.json")
INGEST_DIRS = ("_sessions", "train", "val")
MAX_DIFFERENCES_SHOWN = 3


class StaleOutputError(ValueError):
    """The output folder holds an ingest of another input or other options."""


def fingerprint(location: str | Path) -> dict[str, int]:
    """Files, bytes and newest mtime (ns) under a session's location (a folder or a file).

    Cheap: one ``stat`` per file, no reads. Hidden files are left out like the adapters do.
    """
    path = Path(location)
    if path.is_file():
        stats = [path.stat()]
    else:
        stats = []
        for folder, dirs, files in os.walk(path):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            stats += [Path(folder, f).stat() for f in files if not f.startswith(".")]
    return {
        "files": len(stats),
        "bytes": sum(s.st_size for s in stats),
        "newest_mtime_ns": max((s.st_mtime_ns for s in stats), default=0),
    }


def ingest_key(
    source: str, input_root: str, options: IngestOptions, sessions: Sequence[SessionRef]
) -> dict[str, Any]:
    """Everything that decides an ingest's output bytes, as plain JSON values."""
    key = {
        "version": PROVENANCE_VERSION,
        "source": source,
        "input": str(input_root),
        "options": dataclasses.asdict(options),
        "sessions": {ref.name: fingerprint(ref.location) for ref in sessions},
    }
    return json.loads(json.dumps(key))  # tuples as lists, as read back from the file


def _read(out: str) -> tuple[pafs.FileSystem, str, dict[str, Any] | None, bool]:
    """The folder's filesystem and path, its provenance key (or None), and whether it holds
    any ingest output at all."""
    fs, base = resolve_root(out)
    info = fs.get_file_info(f"{base}/{PROVENANCE_FILE}")
    key = None
    if info.type == pafs.FileType.File:
        with fs.open_input_stream(info.path) as stream:
            key = json.loads(stream.read())
    names = [f"{base}/{name}" for name in (*INGEST_FILES, *INGEST_DIRS)]
    present = any(i.type != pafs.FileType.NotFound for i in fs.get_file_info(names))
    return fs, base, key, present or key is not None


def _describe(value: Any) -> str:
    if isinstance(value, dict) and "files" in value:
        return f"{value['files']} files, {value['bytes']} bytes, newest {value['newest_mtime_ns']}"
    return json.dumps(value)


def differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """What differs between two keys, one phrase each (``what: old -> new``)."""
    found = [
        f"{name}: {_describe(old.get(name))} -> {_describe(new[name])}"
        for name in ("version", "source", "input")
        if old.get(name) != new[name]
    ]
    old_options, new_options = old.get("options", {}), new["options"]
    found += [
        f"--{name.replace('_', '-')} ({name}): {_describe(old_options.get(name))} -> "
        f"{_describe(value)}"
        for name, value in new_options.items()
        if old_options.get(name) != value
    ]
    old_sessions, new_sessions = old.get("sessions", {}), new["sessions"]
    gone = sorted(set(old_sessions) - set(new_sessions))
    added = sorted(set(new_sessions) - set(old_sessions))
    if gone or added:
        found.append(
            f"sessions: {len(old_sessions)} -> {len(new_sessions)} (new: "
            f"{', '.join(added[:3]) or 'none'}; gone: {', '.join(gone[:3]) or 'none'})"
        )
    found += [
        f"session {name}'s files changed: {_describe(old_sessions[name])} -> "
        f"{_describe(fingerprint_now)}"
        for name, fingerprint_now in new_sessions.items()
        if name in old_sessions and old_sessions[name] != fingerprint_now
    ]
    return found


def claim_output(out: str, key: dict[str, Any], *, overwrite: bool = False) -> bool:
    """Make ``out`` this ingest's folder; returns True when it resumes an earlier run of it.

    A folder without ingest output (absent, empty, or holding only other files) is claimed
    by writing the key. One holding this key resumes. ``overwrite`` removes an earlier
    ingest's files first (``remove_ingest``) and starts afresh.

    Raises:
        StaleOutputError: ``out`` holds another ingest (and ``overwrite`` is False).
    """
    fs, base, old, present = _read(out)
    if present and overwrite:
        remove_ingest(out)
        present, old = False, None
    if present:
        if old is None:
            raise StaleOutputError(
                f"{out} holds ingest output without {PROVENANCE_FILE} (written by an older "
                "version, or by hand), so what produced it is unknown; use a new --out, or "
                "--overwrite to remove it first"
            )
        found = differences(old, key)
        if not found:
            return True
        shown = "; ".join(found[:MAX_DIFFERENCES_SHOWN])
        more = len(found) - MAX_DIFFERENCES_SHOWN
        raise StaleOutputError(
            f"{out} holds an ingest of {old.get('source')} {old.get('input')} with other input "
            f"or options ({shown}{f'; and {more} more' if more > 0 else ''}); use a new --out, "
            "or --overwrite to remove that ingest's files first"
        )
    fs.create_dir(base, recursive=True)
    with fs.open_output_stream(f"{base}/{PROVENANCE_FILE}") as stream:
        stream.write(json.dumps(key, indent=1, sort_keys=True).encode())
    return False


def remove_ingest(out: str) -> None:
    """Remove exactly what an ingest writes into ``out`` (its provenance, manifest, summary,
    unit records and shard folders); other files in ``out`` stay."""
    fs, base = resolve_root(out)
    for name in (PROVENANCE_FILE, *INGEST_FILES):
        if fs.get_file_info(f"{base}/{name}").type == pafs.FileType.File:
            fs.delete_file(f"{base}/{name}")
    for name in INGEST_DIRS:
        if fs.get_file_info(f"{base}/{name}").type == pafs.FileType.Directory:
            fs.delete_dir(f"{base}/{name}")
