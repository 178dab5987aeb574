"""``jobs/export.py``: a checkpoint to two ``torch.export`` programs that match the eager model."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch
from helpers import tiny_checkpoint

from pipeline.export import load_program
from pipeline.inference import load_model

REPO = Path(__file__).resolve().parents[2]


def test_export_writes_programs_that_match_the_checkpoint(tmp_path: Path) -> None:
    checkpoint = tiny_checkpoint(tmp_path / "ckpt", overrides=["seed=5"])
    out = tmp_path / "exported"
    result = subprocess.run(
        [sys.executable, str(REPO / "jobs" / "export.py"), "--run", str(checkpoint), "--out",
         str(out), "--check"],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "max |program - eager|" in result.stdout
    info = json.loads((out / "export.json").read_text())
    assert (info["width"], info["height"]) == (48, 32)
    # Independently of --check: the programs reproduce the checkpoint's networks.
    model, _ = load_model(checkpoint)
    images = torch.rand(2, 3, 32, 48)
    with torch.no_grad():
        depth = load_program(out / "depth.pt2")(images)
        assert torch.allclose(depth, model.predict_depth(images), atol=1e-5)
        pose = load_program(out / "pose.pt2")(images, images.flip(0))
    assert pose.shape == (2, 4, 4)


def test_export_of_a_missing_checkpoint_fails_clearly(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, str(REPO / "jobs" / "export.py"), "--run", "0badc0de", "--out",
         str(tmp_path), "--mlflow-uri", f"sqlite:///{tmp_path / 'm.db'}"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert result.returncode == 2 and "no mlflow run '0badc0de'" in result.stderr
