"""Pose inference frames/s on a sequence at the ``paper`` preset's 320x320, on this machine.

A freshly initialised paper-preset model (the speed does not depend on the weights) runs
``pipeline.inference.predict_sequence`` over synthetic frames already at the network size, so
the number is the networks' (two-stream: one depth pass per frame plus one pose pass per pair),
not decoding. Batch sizes 1 and 16; RGB-only pose net for comparison.
"""

from __future__ import annotations

import numpy as np
import torch

from pipeline.build import build_sfm_model
from pipeline.config import load_config
from pipeline.inference import predict_sequence
from pipeline.runtime import tune_cpu_runtime


def _fps(two_stream: bool, batch: int, frames: int) -> float:
    cfg = load_config("paper", overrides=[f"pose_net.two_stream={str(two_stream).lower()}"])
    torch.manual_seed(0)
    model = build_sfm_model(cfg).eval()
    rng = np.random.default_rng(0)
    images = [
        rng.random((cfg.data.height, cfg.data.width, 3), dtype=np.float32) for _ in range(frames)
    ]
    predict_sequence(model, images[: batch + 1], batch_size=batch)  # warm-up
    return predict_sequence(model, images, batch_size=batch).frames_per_s


def benchmark_infer(quick: bool) -> str:
    tune_cpu_runtime()
    frames = 17 if quick else 49
    rows = [
        f"| {'two-stream' if two_stream else 'RGB-only'} | {batch} | "
        f"{_fps(two_stream, batch, frames):.1f} |"
        for two_stream in (True, False)
        for batch in (1, 16)
    ]
    return "\n".join(
        [
            f"`paper` preset networks at 320x320, {frames} frames per measurement, "
            f"{torch.get_num_threads()} torch threads, eval mode, no decoding.",
            "",
            "| pose net | batch | frames/s |",
            "|---|---|---|",
            *rows,
        ]
    )
