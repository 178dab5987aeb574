"""``infra/local/mlflow_server.py`` for real: a tracking server on 127.0.0.1, an ingest job
logging to it over HTTP (artifacts uploaded through the server), the run read back through the
server's API, then stopped with nothing left behind."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ingest.synthetic import SynthConfig, write_dataset

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "infra" / "local" / "mlflow_server.py"
PORT = 5411  # not the default: a developer's own server may be running


def _server(state: Path, store: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args, "--state-dir", str(state), "--store", str(store)],
        capture_output=True,
        text=True,
        timeout=200,
        check=False,
    )


def test_jobs_log_to_a_real_tracking_server(tmp_path: Path) -> None:
    state, store = tmp_path / "state", tmp_path / "store"
    started = _server(state, store, "start", "--port", str(PORT))
    try:
        assert started.returncode == 0, started.stdout + started.stderr
        uri = json.loads((state / "mlflow-server.json").read_text())["tracking_uri"]
        assert uri == f"http://127.0.0.1:{PORT}"
        src, out = tmp_path / "src", tmp_path / "shards"
        write_dataset(
            SynthConfig(num_sequences=1, num_frames=8, width=48, height=32, seed=1),
            "sessions",
            src,
        )
        ingest = subprocess.run(
            [sys.executable, str(REPO / "jobs" / "ingest.py"), "--source", "sessions",
             "--input", str(src), "--out", str(out), "--mlflow-uri", uri, "--workers", "1"],
            capture_output=True, text=True, timeout=300, check=False,
        )  # fmt: skip
        assert ingest.returncode == 0, ingest.stderr[-3000:]
        client = MlflowClient(tracking_uri=uri)
        experiment = client.get_experiment_by_name("ingest")
        assert experiment.artifact_location.startswith("mlflow-artifacts:")
        run = client.search_runs([experiment.experiment_id])[0]
        summary = json.loads((out / "summary.json").read_text())
        assert run.data.tags["dataset_digest"] == summary["digest"]
        assert run.data.metrics["frames"] == 8
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"summary.json", "manifest.parquet"} <= artifacts
        # The artifacts went through the server into its store on disk.
        assert list((store / "artifacts").rglob("manifest.parquet"))
    finally:
        stopped = _server(state, store, "stop")
    assert stopped.returncode == 0 and "stopped" in stopped.stdout
    listing = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True, check=True)
    assert not [line for line in listing.stdout.splitlines() if str(store) in line]
