"""``jobs/evaluate.py --run``: a model (checkpoint folder or mlflow run id) over KITTI-layout
sequences of the synthetic world, with GT poses and depth; real sqlite tracking store."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import tiny_checkpoint
from mlflow.tracking import MlflowClient

from ingest.sources import list_sessions, read_session
from ingest.synthetic import SynthConfig, write_dataset
from pipeline import tracking
from pipeline.metrics import snippet_ate
from pipeline.trajectory import read_trajectory

REPO = Path(__file__).resolve().parents[2]
FRAMES = 12


@pytest.fixture(scope="module")
def kitti(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("eval_kitti")
    write_dataset(
        SynthConfig(num_sequences=2, num_frames=FRAMES, width=96, height=64, seed=4),
        "kitti",
        root,
    )
    return root


def _evaluate(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(REPO / "jobs" / "evaluate.py"), *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_a_checkpoint_is_evaluated_like_the_paper_tables(kitti: Path, tmp_path: Path) -> None:
    checkpoint = tiny_checkpoint(tmp_path / "ckpt")
    out = tmp_path / "eval"
    result = _evaluate(
        "--run", str(checkpoint), "--kitti-odometry", str(kitti), "--sequences", "01",
        "--depth-crop", "none", "--out", str(out), "--no-mlflow",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "Seq. 01" in result.stdout and "ATE 5 frames" in result.stdout
    assert "depth abs rel" in result.stdout  # the synthetic KITTI layout has GT depth
    folder = out / "01"
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["frames"] == FRAMES and metrics["depth_images"] == FRAMES
    assert {p.name for p in folder.iterdir()} >= {
        "trajectory_kitti.txt", "trajectory_tum.txt", "odometry.png", "depth_samples.png",
    }  # fmt: skip
    # The reported ATE is the metric of the written trajectory against the adapter's GT.
    ref = next(r for r in list_sessions("kitti-odometry", kitti) if r.name == "01")
    gt = np.stack([record.pose for record in read_session(ref, jpeg_quality=95)])
    est = read_trajectory(folder / "trajectory_kitti.txt").poses
    assert len(est) == FRAMES and np.allclose(est[0], np.eye(4))
    assert metrics["ate5_mean"] == pytest.approx(snippet_ate(gt, est, 5).mean, rel=1e-6)
    tum = read_trajectory(folder / "trajectory_tum.txt")
    assert np.allclose(tum.poses, est, atol=1e-6)


def test_the_weight_average_is_evaluated_unless_the_trained_weights_are_asked_for(
    kitti: Path, tmp_path: Path
) -> None:
    with_average = tiny_checkpoint(tmp_path / "averaged", seed=0, average_seed=1)
    trained_only = tiny_checkpoint(tmp_path / "trained", seed=0)
    average_only = tiny_checkpoint(tmp_path / "average", seed=1)

    def ate5(checkpoint: Path, *flags: str) -> float:
        out = tmp_path / f"eval-{checkpoint.name}{''.join(flags)}"
        result = _evaluate(
            "--run", str(checkpoint), "--kitti-odometry", str(kitti), "--sequences", "01",
            "--out", str(out), "--no-mlflow", *flags,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
        return json.loads((out / "01" / "metrics.json").read_text())["ate5_mean"]

    assert ate5(with_average) == ate5(average_only)
    assert ate5(with_average, "--trained-weights") == ate5(trained_only)
    assert ate5(average_only) != ate5(trained_only)  # the two weight sets are told apart


def test_a_run_id_is_evaluated_and_logged_as_a_linked_run(kitti: Path, tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    tracker = tracking.Tracker(uri)
    model_run = tracker.start("pretrain-test")
    checkpoint = tiny_checkpoint(tmp_path / "ckpt")
    tracker.log_artifact(checkpoint / "checkpoint.pt", "checkpoint/last")
    tracker.end()

    result = _evaluate(
        "--run", model_run, "--kitti-odometry", str(kitti), "--out", str(tmp_path / "eval"),
        "--mlflow-uri", uri, "--mirror-average", "--static-pairs", "--stride-pairs",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    client = MlflowClient(tracking_uri=uri)
    evaluation_id = client.get_run(model_run).data.tags["evaluated_by"]
    evaluation = client.get_run(evaluation_id)
    assert evaluation.data.tags["model_run_id"] == model_run
    assert evaluation.data.params["mirror_average"] == "True"
    assert evaluation.data.params["trained_weights"] == "False"
    assert evaluation.data.params["static_pairs"] == "True"
    assert evaluation.data.params["stride_pairs"] == "True"
    for sequence in ("00", "01"):  # all sequences by default
        assert np.isfinite(evaluation.data.metrics[f"{sequence}/ate5_mean"])
        assert evaluation.data.metrics[f"{sequence}/static_t_share"] > 0
        assert evaluation.data.metrics[f"{sequence}/stride2_step_ratio"] > 0
        assert evaluation.data.metrics[f"{sequence}/stride2_step_ratio_true"] > 1
        names = {a.path for a in client.list_artifacts(evaluation_id, sequence)}
        assert f"{sequence}/trajectory_kitti.txt" in names and f"{sequence}/odometry.png" in names


def test_unknown_sequences_and_missing_models_are_clear_errors(kitti: Path, tmp_path: Path) -> None:
    checkpoint = tiny_checkpoint(tmp_path / "ckpt")
    result = _evaluate(
        "--run", str(checkpoint), "--kitti-odometry", str(kitti), "--sequences", "42",
        "--no-mlflow", "--out", str(tmp_path / "e"),
    )  # fmt: skip
    assert result.returncode == 2 and "no kitti-odometry sequence(s) ['42']" in result.stderr
    result = _evaluate(
        "--run", str(tmp_path / "nope"), "--kitti-odometry", str(kitti), "--no-mlflow"
    )
    assert result.returncode == 2 and "mlflow is off" in result.stderr
    result = _evaluate("--run", str(checkpoint))
    assert result.returncode == 2 and "--kitti-odometry" in result.stderr
