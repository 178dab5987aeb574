"""jobs/ingest.py for real: a local Ray cluster, real shards, kill-and-rerun.

Marked ``ray``: each test starts Ray (in-process, or a head node it stops again).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import webdataset as wds
from helpers import free_port
from mlflow.tracking import MlflowClient

from ingest.synthetic import SynthConfig, write_dataset
from jobs import ingest as ingest_job
from pipeline.ingest_job import EXIT_REJECTIONS

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.ray
CREEP_M = 0.15


@pytest.fixture(scope="module")
def sessions_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six synthetic fleet sessions with stops, and one broken frame file."""
    root = tmp_path_factory.mktemp("fleet")
    config = SynthConfig(
        num_sequences=6,
        num_frames=70,
        width=128,
        height=96,
        seed=5,
        path="procedural",
        stop_every_s=0.5,
        stop_duration_s=1.5,
        num_movers=0,
    )
    write_dataset(config, "sessions", root)
    first_session = sorted(p for p in root.iterdir() if p.is_dir())[0]
    frame = sorted(first_session.rglob("*.jpg"))[5]
    frame.write_bytes(frame.read_bytes()[: len(frame.read_bytes()) // 2])  # truncated JPEG
    return root


def ground_truth(root: Path) -> tuple[set[str], dict[str, np.ndarray]]:
    """Frames that did not move since the previous one, and every frame's camera position."""
    standing, positions = set(), {}
    for gt_file in root.glob("*/ground_truth.jsonl"):
        for line in gt_file.read_text().splitlines():
            entry = json.loads(line)
            path = str(gt_file.parent / entry["image"])
            positions[path] = np.array(entry["T_world_cam"]).reshape(3, 4)[:, 3]
            if entry["moved"] is False:
                standing.add(path)
    return standing, positions


def input_frames(root: Path) -> set[str]:
    return {str(p) for p in root.rglob("*.jpg")}


def run_in_process(monkeypatch: pytest.MonkeyPatch, source: Path, out: Path, *extra: str) -> int:
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    return ingest_job.main(
        [
            "--source",
            "sessions",
            "--input",
            str(source),
            "--out",
            str(out),
            "--workers",
            "2",
            "--shard-samples",
            "8",
            *extra,
        ]
    )


def test_ingest_job_accounts_for_every_frame_and_reruns_identically(
    sessions_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    mlflow_uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    assert run_in_process(monkeypatch, sessions_root, out, "--mlflow-uri", mlflow_uri) == 0
    manifest = pq.read_table(out / "manifest.parquet").to_pylist()
    # Every input frame exactly once.
    paths = [row["source_path"] for row in manifest]
    assert sorted(paths) == sorted(input_frames(sessions_root))
    fates = [row["fate"] for row in manifest]
    assert fates.count("rejected") == 1
    rejected = next(row for row in manifest if row["fate"] == "rejected")
    assert rejected["reason"] == "truncated"
    # Redundant frames are the standing ones (ground truth: moved == false) or frames that
    # crept less than CREEP_M since the last kept frame while braking or starting (10 cm at
    # 10 Hz is walking pace: a near-duplicate, which is what dedup is for).
    standing, positions = ground_truth(sessions_root)
    last_kept: dict[str, np.ndarray] = {}
    redundant = set()
    for row in manifest:
        position = positions[row["source_path"]]
        if row["fate"] == "kept":
            last_kept[row["session"]] = position
        elif row["fate"] == "redundant":
            redundant.add(row["source_path"])
            crept = np.linalg.norm(position - last_kept[row["session"]])
            assert row["source_path"] in standing or crept < CREEP_M, (row, crept)
    assert standing, "the fixture should contain stops"
    assert len(redundant & standing) >= 0.9 * len(standing)

    summary = json.loads((out / "summary.json").read_text())
    shards = [out / s["name"] for s in summary["shards"]]
    samples = list(wds.WebDataset([str(s) for s in shards], shardshuffle=False).decode("rgb8"))
    assert len(samples) == summary["samples"] == sum(s["num_samples"] for s in summary["shards"])
    assert {s["__key__"] for s in samples} == {r["key"] for r in manifest if r["key"]}
    assert all(s["cur.jpg"].shape == (96, 128, 3) for s in samples)
    assert not list(out.rglob("*.tmp"))
    client = MlflowClient(mlflow_uri)
    (run,) = client.search_runs([client.get_experiment_by_name("ingest").experiment_id])
    assert run.data.tags["dataset_digest"] == summary["digest"]
    assert "manifest.parquet" in {a.path for a in client.list_artifacts(run.info.run_id)}

    # A rerun skips every session and rewrites the same manifest and summary.
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert run_in_process(monkeypatch, sessions_root, out, "--no-mlflow") == 0
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert before == after
    # --strict turns the rejection into a failure.
    strict = run_in_process(monkeypatch, sessions_root, out, "--strict", "--no-mlflow")
    assert strict == EXIT_REJECTIONS


@pytest.fixture
def ray_head(tmp_path: Path):
    """A loopback Ray head (infra/local/ray_head.py) for jobs started as separate processes;
    stopped afterwards, and only it: other Ray instances on the machine are left alone."""
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    script = [sys.executable, str(REPO / "infra" / "local" / "ray_head.py")]
    state = ["--state-dir", str(tmp_path / "ray-head")]
    ports = [str(free_port()) for _ in range(3)]
    started = subprocess.run(
        [*script, "start", *state, "--cpus", "2", "--port", ports[0], "--dashboard-port",
         ports[1], "--agent-port", ports[2]],
        env=env, capture_output=True, text=True, timeout=180, check=False,
    )  # fmt: skip
    try:
        assert started.returncode == 0, started.stdout + started.stderr
        head = json.loads((tmp_path / "ray-head" / "ray-head.json").read_text())
        yield dict(env, RAY_ADDRESS=head["gcs_address"])
    finally:
        subprocess.run([*script, "stop", *state], env=env, capture_output=True, timeout=120)


def test_killed_job_reruns_to_the_same_output(
    sessions_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, ray_head: dict
) -> None:
    # Small chunks make many short units (66), so that the kill lands mid-run however fast a
    # unit is: with one unit per session every record appeared within one poll of the first.
    chunking = ("--chunk-frames", "6")
    reference = tmp_path / "reference"
    assert run_in_process(monkeypatch, sessions_root, reference, *chunking, "--no-mlflow") == 0
    units = len(list(reference.glob("_sessions/*.json")))

    out = tmp_path / "out"
    command = [
        sys.executable,
        str(REPO / "jobs" / "ingest.py"),
        "--source",
        "sessions",
        "--input",
        str(sessions_root),
        "--out",
        str(out),
        "--shard-samples",
        "8",
        *chunking,
        "--no-mlflow",
    ]
    job = subprocess.Popen(
        command, env=ray_head, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 120
    while not list(out.glob("_sessions/*.json")) and time.monotonic() < deadline:
        if job.poll() is not None:
            break
        time.sleep(0.05)
    job.send_signal(signal.SIGKILL)
    job.wait(timeout=30)
    time.sleep(2)  # let Ray reap the dead driver's workers before counting what they finished
    completed = len(list(out.glob("_sessions/*.json")))
    assert 0 < completed < units, "the job was not killed mid-run"
    assert not (out / "manifest.parquet").exists()

    rerun = subprocess.run(command, env=ray_head, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{completed} already complete" in rerun.stderr
    for name in ("manifest.parquet", "summary.json"):
        assert (out / name).read_bytes() == (reference / name).read_bytes()
    for shard in reference.rglob("*.tar"):
        assert (out / shard.relative_to(reference)).read_bytes() == shard.read_bytes()
    assert not list(out.rglob("*.tmp"))
    shutil.rmtree(out)


def test_long_sessions_are_ingested_in_chunks(
    sessions_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    assert (
        run_in_process(monkeypatch, sessions_root, out, "--chunk-frames", "25", "--no-mlflow") == 0
    )
    bounds = [0, 23, 46, 70]  # 70 frames in 3 balanced chunks
    manifest = pq.read_table(out / "manifest.parquet").to_pylist()
    assert sorted(row["source_path"] for row in manifest) == sorted(input_frames(sessions_root))
    order = [(row["session"], row["index"]) for row in manifest]
    assert order == sorted(order)  # session then frame order, across chunks
    summary = json.loads((out / "summary.json").read_text())
    assert summary["parameters"]["chunk_frames"] == 25
    records = sorted(p.name for p in (out / "_sessions").glob("*.json"))
    assert records == sorted(f"{s}.c{c:04d}.json" for s in summary["sessions"] for c in range(3))
    for name, session in summary["sessions"].items():
        assert (session["chunks"], session["frames"]) == (3, 70)
        rows = [row for row in manifest if row["session"] == name]
        assert {row["split"] for row in rows} == {session["split"]}
        for start in bounds[:3]:  # dedup starts afresh: a chunk's first usable frame is kept
            first = next(r for r in rows if r["index"] >= start and r["fate"] != "rejected")
            assert first["fate"] == "kept"
    chunk_of = {i: np.searchsorted(bounds, i, side="right") for i in range(70)}
    shards = [str(out / s["name"]) for s in summary["shards"]]
    assert all(".c000" in s for s in shards)
    samples = list(wds.WebDataset(shards, shardshuffle=False))
    assert len(samples) == summary["samples"]
    for sample in samples:  # no snippet spans two chunks
        indices = json.loads(sample["meta.json"])["frame_indices"]
        assert len({chunk_of[i] for i in indices}) == 1, indices
    # Resume works per chunk: a lost chunk record is redone, to the same bytes.
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    (out / "_sessions" / records[4]).unlink()
    assert (
        run_in_process(monkeypatch, sessions_root, out, "--chunk-frames", "25", "--no-mlflow") == 0
    )
    assert before == {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
