"""The local real-server path end to end: an S3-compatible store (moto's server) and an mlflow
tracking server on 127.0.0.1, started by the ``infra/local`` scripts; ingest writes its shards
to ``s3://``, a 2-worker training reads them from there and logs over HTTP; the results are
checked through the servers' own APIs, then both servers are stopped."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.fs as pafs
import pytest
from helpers import run_local_script
from mlflow.tracking import MlflowClient

from ingest.synthetic import SynthConfig, write_dataset

pytestmark = [pytest.mark.ray, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
S3_PORT, MLFLOW_PORT = 5613, 5413  # not the defaults: a developer's servers may be running
SHARDS = "s3://twostream/shards"
TINY = [
    "data.height=48",
    "data.width=64",
    "depth_net.width_mult=0.25",
    "pose_net.width_mult=0.25",
    "schedule.checkpoint_every=2",
    "schedule.log_every=1",
]


def _job(script: str, args: list[str], env: dict[str, str]) -> None:
    result = subprocess.run(
        [sys.executable, str(REPO / "jobs" / script), *args],
        capture_output=True, text=True, timeout=400, check=False, env=env,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-4000:]


def test_ingest_to_s3_train_from_s3_track_over_http(tmp_path: Path) -> None:
    s3_state, mlflow_state = tmp_path / "s3", tmp_path / "mlflow"
    store = tmp_path / "mlflow-store"
    try:
        run_local_script(
            "s3_server.py", "start", "--port", str(S3_PORT), "--state-dir", str(s3_state)
        )
        run_local_script("mlflow_server.py", "start", "--port", str(MLFLOW_PORT), "--state-dir",
                str(mlflow_state), "--store", str(store))  # fmt: skip
        exports = run_local_script("s3_server.py", "env", "--state-dir", str(s3_state))
        aws = dict(line.removeprefix("export ").split("=", 1) for line in exports.splitlines())
        uri = f"http://127.0.0.1:{MLFLOW_PORT}"
        env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS",)}
        env |= {**aws, "MLFLOW_TRACKING_URI": uri}

        write_dataset(
            SynthConfig(num_sequences=3, num_frames=12, width=64, height=48, seed=6),
            "sessions",
            tmp_path / "src",
        )
        _job("ingest.py", ["--source", "sessions", "--input", str(tmp_path / "src"), "--out",
                           SHARDS, "--shard-samples", "5", "--val-sessions", "session_0002",
                           "--workers", "2"], env)  # fmt: skip
        _job("pretrain.py", ["--shards", SHARDS, "--workers", "2", "--max-steps", "4",
                             "--storage", str(tmp_path / "runs"),
                             *[item for o in TINY for item in ("--set", o)]], env)  # fmt: skip

        # The shards, through the object store's API.
        os.environ.update(aws)  # pyarrow reads the endpoint from the environment
        try:
            s3, path = pafs.FileSystem.from_uri(SHARDS)
            names = [i.path for i in s3.get_file_info(pafs.FileSelector(path, recursive=True))]
        finally:
            for key in aws:
                os.environ.pop(key, None)
        assert any(n.endswith(".tar") and "/train/" in n for n in names)
        assert f"{path}/summary.json" in names and f"{path}/manifest.parquet" in names

        # The runs, through the tracking server's API.
        client = MlflowClient(tracking_uri=uri)
        ingest_run = client.search_runs([client.get_experiment_by_name("ingest").experiment_id])[0]
        train = client.search_runs([client.get_experiment_by_name("pretrain-d1m").experiment_id])
        assert len(train) == 1 and train[0].info.status == "FINISHED"
        run = train[0]
        assert run.data.tags["shards"] == SHARDS
        assert run.data.tags["ingest_run_id"] == ingest_run.info.run_id
        history = client.get_metric_history(run.info.run_id, "train/loss")
        assert [m.step for m in history] == [1, 2, 3, 4]
        assert "val/loss" in run.data.metrics
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id, "checkpoint/last")}
        assert "checkpoint/last/checkpoint.pt" in artifacts
        local = client.download_artifacts(ingest_run.info.run_id, "summary.json", str(tmp_path))
        summary = json.loads(Path(local).read_text())
        assert run.data.tags["dataset_digest"] == summary["digest"]
    finally:
        run_local_script("mlflow_server.py", "stop", "--state-dir", str(mlflow_state))
        run_local_script("s3_server.py", "stop", "--state-dir", str(s3_state))
    listing = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True, check=True)
    assert not [line for line in listing.stdout.splitlines()
                if f"-p {S3_PORT}" in line or str(store) in line]  # fmt: skip
