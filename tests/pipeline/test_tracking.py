"""pipeline/tracking.py against a real sqlite mlflow store in tmp_path (no mocks)."""

from __future__ import annotations

import json
import re
import shutil
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from helpers import free_port
from mlflow.tracking import MlflowClient

from pipeline import ingest_tracking, tracking
from pipeline.tracking import NullTracker, Tracker


@pytest.fixture(scope="module")
def template_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store created by init_store once: its schema migration takes seconds on 2 cores."""
    db = tmp_path_factory.mktemp("template") / "new" / "dir" / "mlflow.db"
    tracking.init_store(f"sqlite:///{db}")
    return db


@pytest.fixture
def uri(template_db: Path, tmp_path: Path) -> str:
    """A fresh, initialised sqlite store under tmp_path (a copy of the template)."""
    db = tmp_path / "store" / "mlflow.db"
    db.parent.mkdir()
    shutil.copyfile(template_db, db)
    return f"sqlite:///{db}"


def test_uri_explicit_beats_env_beats_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(tracking.TRACKING_URI_ENV, "http://tracking.example:5000")
    assert tracking.resolve_tracking_uri("sqlite:////a/b.db") == "sqlite:////a/b.db"
    assert tracking.resolve_tracking_uri() == "http://tracking.example:5000"
    monkeypatch.delenv(tracking.TRACKING_URI_ENV)
    default = tracking.resolve_tracking_uri()
    assert default == f"sqlite:///{tracking.REPO_ROOT}/data/mlflow/mlflow.db"
    assert tracking.sqlite_path(default).is_absolute()
    assert tracking.artifact_root(default) == tracking.REPO_ROOT / "data" / "mlflow" / "artifacts"


def test_relative_sqlite_is_made_absolute(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert tracking.resolve_tracking_uri("sqlite:///runs/m.db") == f"sqlite:///{tmp_path}/runs/m.db"
    assert tracking.resolve_tracking_uri("sqlite:///m.db?timeout=5").endswith("/m.db?timeout=5")


@pytest.mark.parametrize("file_store", ["./mlruns", "mlruns", "/abs/mlruns", "file:///abs/mlruns"])
def test_file_stores_are_refused(file_store: str) -> None:
    with pytest.raises(ValueError, match="file store"):
        tracking.resolve_tracking_uri(file_store)


def test_init_store_creates_the_database_and_experiments_get_absolute_artifacts(
    template_db: Path, uri: str
) -> None:
    assert template_db.is_file()  # init_store made its missing folders too
    experiment_id = tracking.get_or_create_experiment("a/b exp", uri)
    assert tracking.get_or_create_experiment("a/b exp", uri) == experiment_id
    experiment = MlflowClient(uri).get_experiment(experiment_id)
    location = experiment.artifact_location
    assert location == (tracking.sqlite_path(uri).parent / "artifacts" / "a-b exp").as_uri()
    # The dashboard opens it as model training (runs and charts), not as a GenAI experiment.
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"


def test_unreachable_server_fails_fast_naming_the_uri() -> None:
    server = f"http://127.0.0.1:{free_port()}"  # nobody listens there
    expected = re.escape(f"tracking server at {server} is unreachable")
    start = time.monotonic()
    with pytest.raises(tracking.TrackingStoreUnreachableError, match=expected):
        tracking.init_store(server)
    assert time.monotonic() - start < tracking.HEALTH_TIMEOUT_S


def test_run_logs_params_metrics_tags_and_artifacts(uri: str, tmp_path: Path) -> None:
    tracker = Tracker(uri)
    run_id = tracker.start("train", run_name="r1", tags={"stage": "pretrain"})
    long_value = "x" * (tracking.MAX_PARAM_VALUE_CHARS + 10)
    params = {f"p{i}": i for i in range(150)}  # more than one batch
    params |= {"model": {"depth": {"layers": 18}}, "size": (640, 192), "long": long_value}
    tracker.log_params(params)
    assert tracker.log_metrics({"loss": 1.5, "bad key!": 2.0}, step=0) == {
        "loss": 1.5,
        "bad key_": 2.0,
    }
    tracker.log_metrics({"loss": 1.0}, step=1)
    note = tmp_path / "note.txt"
    note.write_text("hello")
    tracker.log_artifact(note, artifact_path="notes")
    tracker.set_tags({"extra": 3})
    tracker.end()

    client = MlflowClient(uri)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert run.info.run_name == "r1"
    assert run.data.params["p149"] == "149"
    assert run.data.params["model.depth.layers"] == "18"
    assert run.data.params["size"] == "[640, 192]"
    assert run.data.params["long.part0"] + run.data.params["long.part1"] == long_value
    assert run.data.tags["stage"] == "pretrain"
    assert run.data.tags["extra"] == "3"
    history = client.get_metric_history(run_id, "loss")
    assert [(m.step, m.value) for m in history] == [(0, 1.5), (1, 1.0)]
    assert [a.path for a in client.list_artifacts(run_id, "notes")] == ["notes/note.txt"]
    local = Path(client.download_artifacts(run_id, "notes/note.txt", str(tmp_path / "dl")))
    assert local.read_text() == "hello"


def test_no_step_is_logged_twice_across_a_resume(uri: str) -> None:
    first = Tracker(uri)
    run_id = first.start("train")
    for step in range(3):
        first.log_metrics({"loss": float(step), "lr": 0.1}, step=step)
    assert first.log_metrics({"loss": 9.0}, step=2) == {}  # same process, same step
    # A restarted worker resumes from an older checkpoint and replays steps 1..3.
    second = Tracker(uri)
    second.resume(run_id)
    assert MlflowClient(uri).get_run(run_id).info.status == "RUNNING"
    logged = [second.log_metrics({"loss": 10.0 + step, "lr": 0.1}, step=step) for step in (1, 2, 3)]
    assert logged == [{}, {}, {"loss": 13.0, "lr": 0.1}]
    second.log_metrics({"new": 1.0}, step=0)  # a key first seen after resume starts fresh
    second.end(tracking.RUN_FAILED)

    client = MlflowClient(uri)
    assert [m.step for m in client.get_metric_history(run_id, "loss")] == [0, 1, 2, 3]
    assert [m.value for m in client.get_metric_history(run_id, "loss")] == [0.0, 1.0, 2.0, 13.0]
    assert [m.step for m in client.get_metric_history(run_id, "lr")] == [0, 1, 2, 3]
    assert client.get_run(run_id).info.status == "FAILED"


def test_a_run_shorter_than_the_sampling_interval_still_gets_system_metrics(uri: str) -> None:
    cpu = "system/rank0/cpu_utilization_percentage"
    tracker = Tracker(uri)
    run_id = tracker.start("train")
    tracker.start_system_metrics(node="rank0", interval_s=60.0)  # no whole interval will pass
    tracker.stop_system_metrics()
    history = MlflowClient(uri).get_metric_history(run_id, cpu)
    assert [m.step for m in history] == [0]
    # A resumed run's sample continues after the steps it already has.
    tracker.start_system_metrics(node="rank0", interval_s=60.0)
    tracker.stop_system_metrics()
    tracker.stop_system_metrics()  # a second stop is harmless
    history = MlflowClient(uri).get_metric_history(run_id, cpu)
    assert sorted(m.step for m in history) == [0, 1]
    tracker.end()


def test_logging_without_a_run_raises(uri: str) -> None:
    with pytest.raises(RuntimeError, match="no active run"):
        Tracker(uri).log_metrics({"loss": 1.0}, step=0)


def test_null_tracker_does_nothing(tmp_path: Path) -> None:
    tracker = NullTracker()
    assert tracker.start("x", run_name="y", tags={"a": 1}) is None
    assert tracker.resume("abc") is None
    tracker.log_params({"a": 1})
    assert tracker.log_metrics({"loss": 1.0}, step=0) == {}
    tracker.log_artifact(tmp_path / "missing.txt")
    tracker.set_tags({"a": 1})
    tracker.log_dataset(str(tmp_path), name="d", digest="0" * 64)
    tracker.end()
    assert not list(tmp_path.iterdir())
    public = {name for name in vars(Tracker) if not name.startswith("_")}
    assert public <= set(dir(NullTracker))


def test_dashboard_command_points_at_the_store(uri: str) -> None:
    command = tracking.dashboard_command(uri)
    assert " ui --backend-store-uri " + uri in command
    assert f"--artifacts-destination {tracking.artifact_root(uri)}" in command
    assert command.endswith("--host 127.0.0.1 --port 5000 --workers 2")
    assert tracking.dashboard_command("http://h:5000") == "open http://h:5000 in a browser"


def make_ingest_output(out: Path) -> dict:
    """A hand-made summary.json and a two-row manifest.parquet in ``out``."""
    out.mkdir()
    pq.write_table(pa.table({"key": ["a", None], "fate": ["kept", "rejected"]}), out / "m.parquet")
    summary = {
        "schema_version": 2,
        "parameters": {"source": "sessions", "resize": None, "rel_threshold": 0.01},
        "frames": 10,
        "kept": 6,
        "redundant": 2,
        "rejected": 2,
        "samples": 4,
        "samples_per_split": {"train": 3, "val": 1},
        "sessions": {
            "drive/0001": {"keep_ratio": 0.75},
            "drive:0001": {"keep_ratio": 0.5},
            "..": {"keep_ratio": 1.0},
        },
        "digest": "ab" * 32,
    }
    (out / ingest_tracking.SUMMARY_FILE).write_text(json.dumps(summary))
    return summary


def test_log_ingest_run(uri: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    summary = make_ingest_output(out)
    run_id = ingest_tracking.log_ingest_run(summary, str(out / "m.parquet"), str(out), uri=uri)

    client = MlflowClient(uri)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert client.get_experiment(run.info.experiment_id).name == "ingest"
    assert run.data.tags["dataset_digest"] == summary["digest"]
    assert run.data.tags["schema_version"] == "2"
    assert run.data.tags["shards_root"] == str(out)
    assert run.data.params == {"source": "sessions", "resize": "None", "rel_threshold": "0.01"}
    assert run.data.metrics == {
        "frames": 10.0,
        "kept": 6.0,
        "redundant": 2.0,
        "rejected": 2.0,
        "samples": 4.0,
        "keep_ratio": 0.75,
        "keep_ratio/drive-0001": 0.75,
        "keep_ratio/drive-0001-7": 0.5,
        "keep_ratio/_..": 1.0,
        "samples/train": 3.0,
        "samples/val": 1.0,
    }
    assert {a.path for a in client.list_artifacts(run_id)} == {"m.parquet", "summary.json"}
    manifest = client.download_artifacts(run_id, "m.parquet", str(tmp_path / "dl"))
    assert pq.read_table(manifest).num_rows == 2
    (dataset,) = run.inputs.dataset_inputs
    assert dataset.dataset.digest == summary["digest"][: tracking.MAX_DATASET_DIGEST_CHARS]
    assert dataset.dataset.name == "out"


def test_log_ingest_run_reads_uris_through_pyarrow_fs(uri: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    summary = make_ingest_output(out)
    root = out.as_uri()
    run_id = ingest_tracking.log_ingest_run(
        summary, f"{root}/m.parquet", root, uri=uri, experiment="e2"
    )
    assert {a.path for a in MlflowClient(uri).list_artifacts(run_id)} == {
        "m.parquet",
        "summary.json",
    }


def test_failed_ingest_logging_marks_the_run_failed(uri: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    summary = make_ingest_output(out)
    with pytest.raises(FileNotFoundError):
        ingest_tracking.log_ingest_run(summary, str(out / "missing.parquet"), str(out), uri=uri)
    (run,) = MlflowClient(uri).search_runs([tracking.get_or_create_experiment("ingest", uri)])
    assert run.info.status == "FAILED"


def test_default_store_refused_inside_a_ray_job_working_dir(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import pipeline.tracking_store as tracking

    unpacked = Path("/tmp/ray/session_1/runtime_resources/working_dir_files/_ray_pkg_x/data/mlflow")
    monkeypatch.setattr(tracking, "DEFAULT_STORE_DIR", unpacked)
    with pytest.raises(ValueError, match="MLFLOW_TRACKING_URI"):
        tracking.default_tracking_uri()
