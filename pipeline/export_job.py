"""``jobs/export.py``: a trained model's checkpoint to two ``torch.export`` programs, checked
against the eager model on request (the outputs are listed in the job's docstring)."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import torch

from pipeline import tracking
from pipeline.config import to_dict
from pipeline.export import DepthPredictor, PosePredictor, export_models, load_program
from pipeline.inference import load_model, resolve_checkpoint

CHECK_BATCH = 3
TOLERANCE = 1e-4
EXIT_BAD_INPUT, EXIT_MISMATCH = 2, 3


def max_difference(model, paths: dict[str, Path], height: int, width: int) -> dict[str, float]:
    """Max abs difference between each reloaded program and the eager model."""
    generator = torch.Generator().manual_seed(0)
    first = torch.rand(CHECK_BATCH, 3, height, width, generator=generator)
    second = torch.rand(CHECK_BATCH, 3, height, width, generator=generator)
    with torch.no_grad():
        depth = (load_program(paths["depth"])(first) - DepthPredictor(model)(first)).abs().max()
        pose = load_program(paths["pose"])(first, second) - PosePredictor(model)(first, second)
    return {"depth": float(depth), "pose": float(pose.abs().max())}


def export_run(args: argparse.Namespace) -> int:
    """Export ``args.run`` into ``args.out`` (and ``--check`` it); returns the exit status."""
    with tempfile.TemporaryDirectory(prefix="export-") as tmp:
        try:
            uri = (
                None if Path(args.run).exists() else tracking.resolve_tracking_uri(args.mlflow_uri)
            )
            source = resolve_checkpoint(args.run, uri=uri, download_to=Path(tmp))
            model, cfg = load_model(source.path)
        except ValueError as error:
            print(f"export: error: {error}", file=sys.stderr)
            return EXIT_BAD_INPUT
    height, width = cfg.data.height, cfg.data.width
    paths = export_models(model, height, width, args.out)
    info = {"height": height, "width": width, "source": args.run, "config": to_dict(cfg)}
    (args.out / "export.json").write_text(json.dumps(info, indent=2) + "\n")
    print(f"exported {paths['depth']} and {paths['pose']} ({width}x{height}, dynamic batch)")
    if args.check:
        differences = max_difference(model, paths, height, width)
        print("max |program - eager|: " + ", ".join(f"{k} {v:.2e}" for k, v in differences.items()))
        if max(differences.values()) > TOLERANCE:
            print(f"export: programs differ from the eager model by > {TOLERANCE}", file=sys.stderr)
            return EXIT_MISMATCH
    return 0
