"""``infra/local/ray_head.py`` against a real Ray head on 127.0.0.1, and ``ray job submit`` of
the ingest job to it, as a user submits it (working dir uploaded, tracking URI in the runtime
env); then the run is checked in the mlflow store and the shards on disk.

Everything runs under an empty ``HOME``, as on a machine that has never run Ray: no
``~/.ray/auth_token`` exists until the start script creates it, and a client with another
token gets one line that names the token's file and the fix."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from ingest.synthetic import SynthConfig, write_dataset

pytestmark = [pytest.mark.ray, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "infra" / "local" / "ray_head.py"
PORT, DASHBOARD_PORT, AGENT_PORT = 6411, 8411, 52411  # not the defaults: a developer's own
# head, or the dashboard agent of any local Ray, may be running


def _env(home: Path) -> dict[str, str]:
    """This process's environment with ``home`` as HOME and no cluster address or token."""
    unset = ("RAY_ADDRESS", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE")
    env = {k: v for k, v in os.environ.items() if k not in unset}
    return {**env, "HOME": str(home)}


def _head(state: Path, home: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args, "--state-dir", str(state)],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
        env=_env(home),
    )


def _cluster_processes(temp_dir: str) -> list[str]:
    out = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True, check=True)
    return [line for line in out.stdout.splitlines() if temp_dir in line and "ps -eo" not in line]


def test_start_submit_ingest_and_stop(tmp_path: Path) -> None:
    state, home = tmp_path / "state", tmp_path / "home"
    home.mkdir()  # empty: this machine has never run Ray
    ports = ["--port", str(PORT), "--dashboard-port", str(DASHBOARD_PORT), "--cpus", "2"]
    ports += ["--agent-port", str(AGENT_PORT)]
    started = _head(state, home, "start", *ports)
    try:
        assert started.returncode == 0, started.stdout + started.stderr
        token = home / ".ray" / "auth_token"
        assert token.is_file() and len(token.read_text().strip()) >= 32, "token auth stays on"
        head = json.loads((state / "ray-head.json").read_text())
        assert head["gcs_address"] == f"127.0.0.1:{PORT}"
        again = _head(state, home, "start", *ports)  # idempotent: the same head is reused
        assert again.returncode == 0 and "already running" in again.stdout
        assert json.loads((state / "ray-head.json").read_text())["pid"] == head["pid"]
        assert '"healthy": true' in _head(state, home, "status").stdout

        src, out = tmp_path / "src", tmp_path / "shards"
        write_dataset(
            SynthConfig(num_sequences=2, num_frames=8, width=48, height=32, seed=1),
            "sessions",
            src,
        )
        uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
        runtime_env = {"excludes": [".git"], "env_vars": {"MLFLOW_TRACKING_URI": uri}}
        submitted = subprocess.run(
            [str(Path(sys.executable).with_name("ray")), "job", "submit", "--address",
             head["dashboard_url"], "--working-dir", ".", "--runtime-env-json",
             json.dumps(runtime_env), "--", sys.executable, "jobs/ingest.py", "--source",
             "sessions", "--input", str(src), "--out", str(out)],
            cwd=REPO, capture_output=True, text=True, timeout=300, check=False, env=_env(home),
        )  # fmt: skip
        assert submitted.returncode == 0, submitted.stdout[-3000:] + submitted.stderr[-3000:]
        assert "succeeded" in submitted.stdout
        summary = json.loads((out / "summary.json").read_text())
        assert summary["frames"] == 16
        client = MlflowClient(tracking_uri=uri)
        runs = client.search_runs([client.get_experiment_by_name("ingest").experiment_id])
        assert runs[0].data.tags["dataset_digest"] == summary["digest"]

        # A machine whose token is not the head's: the start script and a job each say so
        # in one line that names the token's file and the fix.
        other = tmp_path / "other-home"
        (other / ".ray").mkdir(parents=True)
        (other / ".ray" / "auth_token").write_text("0" * 64)
        refused = _head(state, other, "status")
        assert refused.returncode == 1
        assert "refuses the token in ~/.ray/auth_token" in refused.stderr
        assert "ray_head.py stop" in refused.stderr
        job = subprocess.run(
            [sys.executable, "jobs/ingest.py", "--source", "sessions", "--input", str(src),
             "--out", str(tmp_path / "refused"), "--no-mlflow"],
            cwd=REPO, capture_output=True, text=True, timeout=120, check=False,
            env={**_env(other), "RAY_ADDRESS": head["gcs_address"]},
        )  # fmt: skip
        assert job.returncode == 2, job.stderr[-3000:]
        last = job.stderr.strip().splitlines()[-1]
        assert last.startswith("ingest: error: the Ray cluster at RAY_ADDRESS=127.0.0.1:")
        assert "~/.ray/auth_token" in last and "Traceback" not in job.stderr
    finally:
        stopped = _head(state, home, "stop")
    assert stopped.returncode == 0 and "stopped" in stopped.stdout
    assert not (state / "ray-head.json").exists()
    assert _cluster_processes(head["temp_dir"]) == []
    assert not Path(head["temp_dir"]).exists()  # its sessions and logs went with it
    assert _head(state, home, "stop").returncode == 0  # stopping twice is harmless
