"""The training job's driver side without Ray: input checks, run names, init-from, mlflow run.

Real shards (ingested from the synthetic world) and a real sqlite tracking store in tmp_path.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from helpers import TINY_MODEL, tiny_checkpoint
from mlflow.tracking import MlflowClient

from ingest.run import ingest_sequential
from ingest.session import IngestOptions
from ingest.synthetic import SynthConfig, write_dataset
from pipeline import tracking
from pipeline.config import load_config
from pipeline.job_output import (
    RESULT_BEST,
    RESULT_CHECKPOINT,
    RESULT_RUN,
    RESULT_STOPPED,
    job_result,
)
from pipeline.training_cli import build_parser
from pipeline.training_job import (
    JobError,
    check_shards,
    lineage_tags,
    open_run,
    resolve_init_from,
    resolve_preset,
    stable_run_name,
)

TINY = TINY_MODEL


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 sessions x 10 frames, 4 samples per shard: 6 train shards (4, 4) and val (4, 4)."""
    root = tmp_path_factory.mktemp("job_shards")
    write_dataset(
        SynthConfig(num_sequences=3, num_frames=10, width=48, height=32, seed=5, path="procedural"),
        "sessions",
        root / "src",
    )
    options = IngestOptions(
        max_samples_per_shard=4, val_fraction=0.0, val_sessions=("session_0002",)
    )
    ingest_sequential("sessions", root / "src", str(root / "shards"), options)
    return root / "shards"


def test_check_shards_accepts_a_good_set_and_names_each_problem(
    shards: Path, tmp_path: Path
) -> None:
    cfg = load_config("cpu", overrides=TINY)
    summary = check_shards(str(shards), cfg, workers=2)
    assert summary["samples_per_split"]["val"] > 0

    with pytest.raises(JobError, match=r"summary\.json does not exist"):
        check_shards(str(tmp_path / "nowhere"), cfg, workers=1)
    with pytest.raises(JobError, match="fewer than the 9 workers"):
        check_shards(str(shards), load_config("cpu", overrides=[*TINY, "optim.batch_size=9"]), 9)
    with pytest.raises(JobError, match="does not split over 3 workers"):
        check_shards(str(shards), cfg, workers=3)
    with pytest.raises(JobError, match="context_offsets"):
        check_shards(str(shards), load_config("cpu", overrides=["data.context_offsets=[-2, 2]"]), 1)
    with pytest.raises(JobError, match="cannot fill one batch"):
        check_shards(str(shards), load_config("cpu", overrides=["optim.batch_size=64"]), 2)

    # A shard set of another schema version is refused, naming the summary file.
    other = tmp_path / "other"
    shutil.copytree(shards, other)
    summary_path = other / "summary.json"
    summary_path.write_text(json.dumps({**summary, "schema_version": 99}))
    with pytest.raises(JobError, match="schema 99"):
        check_shards(str(other), cfg, workers=1)
    # A summary listing a shard that is gone.
    first = next(s["name"] for s in summary["shards"] if s["split"] == "train")
    summary_path.write_text(json.dumps(summary))
    (other / first).unlink()
    with pytest.raises(JobError, match="do not exist"):
        check_shards(str(other), cfg, workers=1)


def test_run_name_is_stable_and_changes_with_what_defines_the_result() -> None:
    cfg = load_config("cpu")
    name = stable_run_name("pretrain-d1m", cfg, "digest", "", "pretrain")
    assert name == stable_run_name("pretrain-d1m", load_config("cpu"), "digest", "", "pretrain")
    assert name.startswith("pretrain-d1m-")
    others = {
        stable_run_name(
            "pretrain-d1m", load_config("cpu", overrides=["seed=1"]), "digest", "", "pretrain"
        ),
        stable_run_name("pretrain-d1m", cfg, "other", "", "pretrain"),
        stable_run_name("pretrain-d1m", cfg, "digest", "/ckpt", "pretrain"),
    }
    assert name not in others and len(others) == 3


def test_preset_follows_the_hardware_unless_named() -> None:
    assert resolve_preset("auto", 0.0) == "cpu"
    assert resolve_preset("auto", 1.0) == "paper"
    assert resolve_preset("paper", 0.0) == "paper"


def test_finetune_requires_shards_and_init_from() -> None:
    parser = build_parser("finetune", "")
    with pytest.raises(SystemExit):
        parser.parse_args(["--workers", "2"])
    args = parser.parse_args(["--shards", "x", "--init-from", "y", "--set", "seed=3"])
    assert args.overrides == ["seed=3"] and args.preset == "auto"
    assert build_parser("pretrain", "").parse_args([]).shards.endswith("d1m")


def test_init_from_a_checkpoint_folder_file_or_mlflow_run(tmp_path: Path) -> None:
    folder = tiny_checkpoint(tmp_path / "ckpt")
    assert resolve_init_from(str(folder), uri=None, download_to=tmp_path).path == str(folder)
    by_file = resolve_init_from(str(folder / "checkpoint.pt"), uri=None, download_to=tmp_path)
    assert by_file.path == str(folder / "checkpoint.pt") and by_file.run is None
    # A checkpoint file of another name is that file, not its folder's checkpoint.pt.
    other = folder / "best.pt"
    shutil.copy(folder / "checkpoint.pt", other)
    assert resolve_init_from(str(other), uri=None, download_to=tmp_path).path == str(other)
    assert resolve_init_from("", uri=None, download_to=tmp_path) is None
    with pytest.raises(JobError, match="mlflow is off"):
        resolve_init_from("0123abcd", uri=None, download_to=tmp_path)

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    with pytest.raises(JobError, match="no mlflow run"):
        resolve_init_from("0123abcd", uri=uri, download_to=tmp_path / "dl")
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("pretrain-test", run_name="source")
    with pytest.raises(JobError, match="has no artifact"):
        resolve_init_from(run_id, uri=uri, download_to=tmp_path / "dl")
    tracker.log_artifact(folder / "checkpoint.pt", "checkpoint/last")
    tracker.end()
    initial = resolve_init_from(run_id, uri=uri, download_to=tmp_path / "dl")
    assert (Path(initial.path) / "checkpoint.pt").is_file()
    assert initial.run["run_id"] == run_id and initial.run["experiment_name"] == "pretrain-test"
    tags = lineage_tags(initial.run, uri)
    assert tags["init_from_run_id"] == run_id
    assert run_id in tags["mlflow.note.content"]


def test_open_run_starts_once_then_resumes_the_same_run(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    state_file = tmp_path / "runs" / "job" / "mlflow_run.json"
    kwargs = {
        "experiment": "pretrain-test",
        "run_name": "job",
        "tags": {"stage": "pretrain"},
        "params": {"optim.lr_depth": 1e-3},
        "dataset": (str(tmp_path), "shards", "abc123"),
    }
    first, resumed = open_run(tracking.Tracker(uri), uri, state_file, **kwargs)
    assert not resumed and json.loads(state_file.read_text())["run_id"] == first
    second, resumed = open_run(tracking.Tracker(uri), uri, state_file, **kwargs)
    assert resumed and second == first
    run = MlflowClient(tracking_uri=uri).get_run(first)
    assert run.data.params["optim.lr_depth"] == "0.001"
    assert run.data.tags["stage"] == "pretrain"
    assert run.inputs.dataset_inputs[0].dataset.digest == "abc123"
    # Another store: the saved id means nothing there, so a new run starts.
    other = f"sqlite:///{tmp_path / 'other.db'}"
    tracking.init_store(other)
    third, resumed = open_run(tracking.Tracker(other), other, state_file, **kwargs)
    assert not resumed and third != first
    assert open_run(tracking.NullTracker(), None, state_file, **kwargs) == (None, False)


def test_the_ingest_run_of_a_dataset_is_found_by_its_digest(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    assert tracking.find_ingest_run(uri, "abc") is None  # no ingest experiment yet
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("ingest", tags={"dataset_digest": "abc"})
    tracker.end()
    tracker.start("ingest", tags={"dataset_digest": "other"})
    tracker.end()
    assert tracking.find_ingest_run(uri, "abc") == run_id
    assert tracking.find_ingest_run(uri, "missing") is None


def test_job_result_reads_the_lines_a_job_prints() -> None:
    stdout = "\n".join(
        [
            "pretrain: done at step 8; loss 0.1000",
            f"{RESULT_CHECKPOINT}/runs/a/checkpoint_2",
            f"{RESULT_BEST}/runs/a/checkpoint_1",
            f"{RESULT_RUN}0123abcd; models runs:/0123abcd/depth_model",
            "dashboard: mlflow ui ...",
        ]
    )
    assert job_result(stdout) == {
        "checkpoint": "/runs/a/checkpoint_2",
        "best_checkpoint": "/runs/a/checkpoint_1",
        "run_id": "0123abcd",
    }
    assert job_result("no mlflow\ncheckpoint: none") == {"checkpoint": "none"}
    stopped = f"{RESULT_STOPPED}training collapsed: rank 0: step 7: no gradient ...\n"
    assert job_result(stopped + f"{RESULT_CHECKPOINT}none\n{RESULT_RUN}0123abcd") == {
        "stopped": "training collapsed: rank 0: step 7: no gradient ...",
        "checkpoint": "none",
        "run_id": "0123abcd",
    }
