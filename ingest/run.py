"""Ingest a whole source in this process, unit after unit (no Ray).

For small data, tests and benchmarks; ``jobs/ingest.py`` runs the same per-unit work (a
session, or a chunk of a long one) as Ray tasks. The output folder is claimed and completed
units are skipped exactly as in the job (``ingest.provenance``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ingest.manifest import (
    iter_records,
    load_session_record,
    save_session_record,
    write_manifest_and_summary,
)
from ingest.provenance import claim_output, ingest_key
from ingest.records import SessionRef
from ingest.session import IngestOptions, SessionResult, ingest_session
from ingest.sources import list_sessions, plan_units, read_session


def ingest_unit(unit: SessionRef, out: str, options: IngestOptions) -> SessionResult:
    """Read, ingest and record one unit (a session or a chunk of one); its record, written
    last, marks it complete. The job's Ray task and ``ingest_sequential`` both run this."""
    frames = list(read_session(unit, jpeg_quality=options.jpeg_quality))
    result = ingest_session(frames, source=unit.source, root=out, options=options, chunk=unit.chunk)
    save_session_record(out, result)
    return result


def ingest_sequential(
    source: str, input_root: str | Path, out: str, options: IngestOptions
) -> dict[str, Any]:
    """Ingest every session of ``input_root`` into ``out``; returns the summary.

    Raises:
        ingest.provenance.StaleOutputError: ``out`` holds an ingest of another input or
            other options.
    """
    refs = list_sessions(source, input_root)
    claim_output(out, ingest_key(source, str(input_root), options, refs))
    units = plan_units(refs, options.chunk_frames)
    for unit in units:
        if load_session_record(out, unit.unit) is None:
            ingest_unit(unit, out, options)
    records = iter_records(out, [unit.unit for unit in units])
    return write_manifest_and_summary(out, records, {"source": source, **vars(options)})
