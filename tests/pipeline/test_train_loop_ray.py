"""fit() for real: 2 Ray Train workers (gloo, DDP) over real shards; resume by run name.

Marked ``ray``: starts a local Ray in this process and shuts it down.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from ingest.run import ingest_sequential
from ingest.session import IngestOptions
from ingest.synthetic import SynthConfig, write_dataset
from pipeline.checkpoint import AVERAGE_KEY, load_checkpoint
from pipeline.config import load_config
from pipeline.train_loop import JobSpec, fit

pytestmark = [pytest.mark.ray, pytest.mark.slow]


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("train_data")
    write_dataset(
        SynthConfig(
            num_sequences=4,
            num_frames=14,
            width=64,
            height=48,
            seed=2,
            path="procedural",
            stop_every_s=0.0,
            num_movers=0,
        ),
        "sessions",
        root / "src",
    )
    options = IngestOptions(max_samples_per_shard=6, val_fraction=0.0)
    ingest_sequential("sessions", root / "src", str(root / "shards"), options)
    return root / "shards"


def test_two_workers_train_checkpoint_and_resume(
    shards: Path, tmp_path: Path, local_ray: None
) -> None:
    cfg = load_config(
        "cpu",
        overrides=[
            "data.height=48",
            "data.width=64",
            "depth_net.width_mult=0.25",
            "pose_net.width_mult=0.25",
            "optim.batch_size=4",
            "schedule.checkpoint_every=2",
            "optim.weight_average_decay=0.9",
        ],
    )
    job = JobSpec(
        shards=str(shards),
        storage=str(tmp_path / "runs"),
        run_name="test-run",
        workers=2,
        loader_workers=1,
        max_steps=4,
    )
    result = fit(cfg, job)
    assert result.checkpoint is not None
    with result.checkpoint.as_directory() as directory:
        checkpoint = load_checkpoint(directory)
    assert checkpoint["state"]["step"] == 4
    # Rank 0 kept the weight average through every step.
    assert checkpoint[AVERAGE_KEY]["updates"] == 4
    assert checkpoint["state"]["samples_seen"] == 4 * cfg.optim.batch_size
    assert result.metrics["step"] == 4 and result.metrics["loss"] > 0

    # Same storage and name with a larger budget: resumes at step 4 instead of starting over.
    resumed = fit(cfg, JobSpec(**{**job.__dict__, "max_steps": 6}))
    with resumed.checkpoint.as_directory() as directory:
        checkpoint = load_checkpoint(directory)
    assert checkpoint["state"]["step"] == 6
    assert checkpoint[AVERAGE_KEY]["updates"] == 6  # continued, not restarted


def test_fit_rejects_a_relative_storage_path_and_missing_shards(tmp_path: Path) -> None:
    cfg = load_config("cpu")
    with pytest.raises(ValueError, match="must be absolute"):
        fit(cfg, JobSpec(shards=str(tmp_path), storage="runs", run_name="x"))
    with pytest.raises(ValueError, match=r"summary\.json does not exist"):
        fit(cfg, JobSpec(shards=str(tmp_path), storage=str(tmp_path / "runs"), run_name="x"))
