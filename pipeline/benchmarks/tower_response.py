"""Which of the pose net's towers carries the motion, and how does it grow with the step?

    python jobs/benchmark.py tower-response --name NAME --checkpoint DIR [--strides 0,1,2,3,4]
        [--every 3] [--threads 1]

A trained two-stream pose net (``fusion="mean"``) answers with the mean of its two towers'
pose vectors. On the learning benchmark's validation worlds (never the test worlds), every
``--every``-th frame is paired with the frame k later for each stride k of ``--strides``
(k = 0: the frame with itself), and each tower's own vector (``PoseNet.tower_predictions``,
before the fusion; in the net's own units) and the fused one are summarised: the mean
translation length, the mean forward component, the spread of the sideways component and of
the yaw, and, for every stride, the translation length over that at k = 1. A tower whose
numbers do not change with k is not comparing its frames; a fused answer whose growth with k
is its RGB tower's is that tower's alone. The ``truth`` row is the true motion with its
translation in the model's depth units (each pair's metres times median(predicted) /
median(true depth) of its first frame): its length grows as k, and the fused length over it
says whether the net's step falls short at one stride and not another. The record goes to
``data/probe/NAME.json``.
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from models.geometry import transform_to_pose_vec
from pipeline import cli
from pipeline.benchmarks.learning_worlds import VAL_FRAMES, VAL_PATHS, VAL_SEED
from pipeline.benchmarks.probe import OUT, World, frame_tensor, render_worlds, strides_arg
from pipeline.benchmarks.world_truth import depth_scale, true_pair_motions
from pipeline.inference import load_model
from pipeline.runtime import tune_cpu_runtime

SIDEWAYS, FORWARD, YAW = 0, 2, 4  # pose-vector components [tx, ty, tz, rx, ry, rz]


def pair_vectors(model, world: World, stride: int, every: int) -> dict[str, torch.Tensor]:
    """(N, 6) pose vectors of the pairs (t, t + stride) for t = 0, every, 2 every, ... of one
    world: each tower's own ("rgb", "depth") and the fused one ("fused"), and the truth's
    ``T_second_first`` with its translation in the model's depth units ("truth": metres times
    median(predicted) / median(true depth) of the first frame)."""
    frames = frame_tensor(world.frames)  # (F, 3, H, W)
    first = list(range(0, len(frames) - stride, every))
    second = [t + stride for t in first]
    a, b = frames[first], frames[second]
    with torch.no_grad():
        disp_a = model.depth_net(a)[0]  # (N, 1, H, W)
        pair = model.pose_net_inputs(a, b, model.pose_disparity(a, disp_a), model.pose_disparity(b))
        vectors = dict(model.pose_net.tower_predictions(*pair))
        vectors["fused"] = model.pose_net(*pair)
        predicted_depth = model.depth_from_disp(disp_a)[:, 0]  # (N, H, W)
    truth = transform_to_pose_vec(true_pair_motions(world, first, second)).float()
    pairs = zip(predicted_depth, first, strict=True)
    scales = torch.tensor([depth_scale(depth, world, t) for depth, t in pairs])
    truth[:, :3] *= scales[:, None]
    return vectors | {"truth": truth}


def summarise(vectors: torch.Tensor) -> dict[str, float]:
    """Mean translation length, mean forward component, sideways and yaw spread of (N, 6)."""
    return {
        "length": float(vectors[:, :3].norm(dim=-1).mean()),
        "forward": float(vectors[:, FORWARD].mean()),
        "sideways_std": float(vectors[:, SIDEWAYS].std()),
        "yaw_std": float(vectors[:, YAW].std()),
    }


def tower_response(model, worlds: list[World], strides: tuple[int, ...], every: int
                   ) -> dict[str, dict[str, dict[str, float]]]:  # fmt: skip
    """{stream: {"k=K": summary}} over the worlds' pairs at each stride, with each summary's
    ``length_vs_1``: its length over that at stride 1 (when 1 is among the strides)."""
    model.eval()
    result: dict[str, dict[str, dict[str, float]]] = {}
    for k in strides:
        pooled: dict[str, list[torch.Tensor]] = {}
        for world in worlds:
            for stream, vectors in pair_vectors(model, world, k, every).items():
                pooled.setdefault(stream, []).append(vectors)
        for stream, parts in pooled.items():
            result.setdefault(stream, {})[f"k={k}"] = summarise(torch.cat(parts))
    if 1 in strides:
        for rows in result.values():
            unit = rows["k=1"]["length"]
            for row in rows.values():
                row["length_vs_1"] = row["length"] / unit if unit > 0 else float("nan")
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="benchmark tower-response", description=__doc__,
                                formatter_class=cli.HelpFormatter)  # fmt: skip
    p.add_argument("--name", required=True)
    p.add_argument("--checkpoint", required=True, help="a trained model's checkpoint folder")
    p.add_argument("--strides", type=strides_arg, default=(0, 1, 2, 3, 4))
    p.add_argument("--every", type=int, default=3, help="every N-th validation frame a pair")
    p.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's)")
    args = p.parse_args(argv)
    tune_cpu_runtime()
    if args.threads:
        torch.set_num_threads(args.threads)
    model, cfg = load_model(args.checkpoint)
    worlds = render_worlds(VAL_PATHS, VAL_SEED, len(VAL_PATHS), VAL_FRAMES,
                           cfg.data.width, cfg.data.height)  # fmt: skip
    response = tower_response(model, worlds, args.strides, args.every)
    for stream, rows in response.items():
        for k, row in rows.items():
            text = "  ".join(f"{key} {value:+.4f}" for key, value in row.items())
            print(f"{args.name} {stream:5s} {k}: {text}", flush=True)
    record = {"name": args.name, "argv": argv or sys.argv[1:], "response": response,
              "fusion": cfg.pose_net.fusion, "two_stream": cfg.pose_net.two_stream}  # fmt: skip
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{args.name}.json").write_text(json.dumps(record, indent=1, default=float))
    return 0
