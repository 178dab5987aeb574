"""Export a trained model's depth and pose networks as ``torch.export`` programs.

    python jobs/export.py --run <mlflow run id | checkpoint folder> --out DIR [--check]

Writes ``DIR/depth.pt2`` (image (B, 3, H, W) in [0, 1] -> depth (B, 1, H, W)) and
``DIR/pose.pt2`` ((rgb_first, rgb_second) -> ``T_second_first`` (B, 4, 4)) at the model's
training size, with a dynamic batch (``pipeline/export.py``), plus ``DIR/export.json`` (input
size, source, config). ``--check`` reloads both programs and compares them with the eager model
on random images (max abs difference printed; non-zero exit above the tolerance). Load them
with ``torch.export.load(path).module()``; no project code is needed to run them.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):
    # Run as `python jobs/NAME.py`: the repository root replaces jobs/ on sys.path, where
    # jobs/ingest.py would shadow the ingest package (see jobs/_bootstrap.py).
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from jobs._bootstrap import prepare_process

prepare_process()  # before anything imports ray

import argparse
import json
import tempfile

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="export", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--run", required=True, help="mlflow run id or checkpoint folder")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--check", action="store_true", help="compare the programs with eager")
    p.add_argument("--mlflow-uri", default=None, help="for a run id (default: env / local)")
    args = p.parse_args(argv)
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


if __name__ == "__main__":
    raise SystemExit(main())
