"""Shared fixtures of the ingest tests: the small synthetic datasets of the source-adapter
tests, one per source, written once per test module (``tests/source_datasets.py``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from source_datasets import CONFIG, LAYOUT, NUM_SEQUENCES

from ingest.synthetic import make_sequence, write_dataset


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One small dataset per source (written once for the module)."""
    roots = {}
    for source, layout in LAYOUT.items():
        roots[source] = tmp_path_factory.mktemp(layout)
        write_dataset(CONFIG, layout, roots[source])
    return roots


@pytest.fixture(scope="module")
def sequences() -> list:
    return [make_sequence(CONFIG, i) for i in range(NUM_SEQUENCES)]
