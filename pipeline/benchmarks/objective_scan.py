"""Does the objective ask for the true turns and steps? The photometric loss around the truth.

    python jobs/benchmark.py objective-scan --name NAME [--checkpoint DIR]
        [--config FILE.toml] [--set KEY=VALUE ...] [--every 5]

On the learning benchmark's validation worlds (``learning_worlds``, rendered at the network
input as the probes do; never the test worlds), every ``--every``-th frame is a target with
its contexts one frame before and after, and the photometric loss (the objective as trained:
SSIM + L1, auto-mask, per-pixel minimum; the smoothness term left out) is evaluated for
motions around the truth:

- without ``--checkpoint``: with the **true depth** (the sky at ``SKY_DEPTH_M``) and the true
  motions with their yaw scaled by ``YAW_SCALES`` or their translation by ``STEP_SCALES``. It
  says what the objective asks for at this input size when the depth is right: the rise from
  the truth is the pressure towards it.
- with ``--checkpoint``: with a **trained model's depth** (every scale, as in training) and
  its own predicted motions, alone and with the yaw or the whole rotation replaced by the
  truth's, zeroed or doubled, against the true motions (translation in the model's depth
  units: the true step times median(predicted) / median(true depth)). A model whose own
  motions lose clearly to the truth is not at the objective's optimum: what stops it is its
  learning, not a forgiving loss. Also printed: the yaw gain and correlation, and how the
  predicted sideways direction of travel follows the true yaw (along a bend the chord points
  into the turn, so the true direction follows it closely).

The record goes to ``data/probe/NAME.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable

import numpy as np
import torch

from models.geometry import pose_vec_to_transform, transform_to_pose_vec
from models.losses import multiscale_loss
from models.sfm import SfMModel
from pipeline import cli
from pipeline.benchmarks.learning_worlds import VAL_FRAMES, VAL_PATHS, VAL_SEED
from pipeline.benchmarks.probe import OUT, World, frame_tensor, render_worlds
from pipeline.benchmarks.world_truth import depth_scale, true_context_motions
from pipeline.build import build_sfm_model
from pipeline.config import load_config
from pipeline.inference import load_model
from pipeline.runtime import tune_cpu_runtime

YAW, STEP = 4, slice(0, 3)  # pose-vector components [tx, ty, tz, rx, ry, rz]
YAW_SCALES = (0.0, 0.5, 1.0, 1.5, 2.0)
STEP_SCALES = (0.5, 0.8, 1.0, 1.25, 2.0)
SKY_DEPTH_M = 200.0  # the rendered depth is 0 on the sky: far enough for no parallax
# (name, how the motions (N, 6) are made from the predicted and the true ones (N, 6))
MODEL_VARIANTS: tuple[tuple[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]], ...] = (
    ("predicted", lambda p, t: p),
    ("predicted, true yaw", lambda p, t: _with(p, YAW, t[:, YAW])),
    ("predicted, no yaw", lambda p, t: _with(p, YAW, 0.0)),
    ("predicted, yaw doubled", lambda p, t: _with(p, YAW, 2.0 * p[:, YAW])),
    ("predicted, true rotation", lambda p, t: _with(p, slice(3, 6), t[:, 3:])),
    ("true", lambda p, t: t),
    ("true, no yaw", lambda p, t: _with(t, YAW, 0.0)),
)


def _with(vec: torch.Tensor, part, value) -> torch.Tensor:
    out = vec.clone()
    out[:, part] = value
    return out


def scaled(vec: torch.Tensor, part, scale: float) -> torch.Tensor:
    """(N, 6) pose vectors with the components ``part`` multiplied by ``scale``."""
    return _with(vec, part, scale * vec[:, part])


def true_vectors(world: World, t: int) -> torch.Tensor:
    """(2, 6) float64 pose vectors of ``T_ctx_tgt`` for the contexts t-1 and t+1 of target t."""
    return transform_to_pose_vec(true_context_motions(world, t))


def sample(world: World, t: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Target (1, 3, H, W), contexts (1, 2, 3, H, W) in [0, 1], K (1, 3, 3) of target t."""
    frames = frame_tensor(world.frames[t - 1 : t + 2])
    return frames[1:2], frames[0::2][None], torch.from_numpy(world.K).float()[None]


def true_depth(world: World, t: int) -> torch.Tensor:
    """(1, 1, H, W) the rendered depth of frame t in metres, the sky at ``SKY_DEPTH_M``."""
    depth = torch.from_numpy(world.depth[t]).clone()
    depth[depth <= 0] = SKY_DEPTH_M
    return depth[None, None].float()


def true_depth_loss(model: SfMModel, inputs: tuple[torch.Tensor, ...], depth: torch.Tensor,
                    vec: torch.Tensor) -> float:  # fmt: skip
    """The photometric loss of a target's ``sample`` ``inputs`` with its ``true_depth`` and
    the motions ``vec`` (2, 6)."""
    tgt, ctx, K = inputs
    warped, valid = model.warp_contexts(ctx, depth, pose_vec_to_transform(vec.float())[None], K)
    spec = model.objective_spec
    loss = multiscale_loss(tgt, ctx, [warped], [1.0 / depth], ssim_weight=spec.ssim_weight,
                           smoothness_weight=0.0, automask=spec.automask,
                           min_over_sources=spec.min_over_sources, valid=[valid])  # fmt: skip
    return float(loss.photometric)


def scan_true_depth(model: SfMModel, worlds: list[World], every: int) -> dict[str, list[float]]:
    """Mean loss at each of ``YAW_SCALES`` and ``STEP_SCALES`` (true depth), over the targets."""
    totals = {"yaw": np.zeros(len(YAW_SCALES)), "step": np.zeros(len(STEP_SCALES))}
    count = 0
    for world in worlds:
        for t in range(1, len(world.frames) - 1, every):
            inputs, depth, truth = sample(world, t), true_depth(world, t), true_vectors(world, t)
            for name, part, scales in (("yaw", YAW, YAW_SCALES), ("step", STEP, STEP_SCALES)):
                for i, s in enumerate(scales):
                    totals[name][i] += true_depth_loss(model, inputs, depth,
                                                       scaled(truth, part, s))  # fmt: skip
            count += 1
    return {name: (values / count).tolist() for name, values in totals.items()}


def scan_model(model: SfMModel, worlds: list[World], every: int) -> dict:
    """Mean loss of each of ``MODEL_VARIANTS`` with the model's depth, and the predicted and
    true pose vectors of the forward pairs (for the yaw and direction statistics)."""
    totals, count, predicted, true = np.zeros(len(MODEL_VARIANTS)), 0, [], []
    for world in worlds:
        for t in range(1, len(world.frames) - 1, every):
            tgt, ctx, K = sample(world, t)
            with torch.no_grad():
                net_tgt, net_ctx = model.network_inputs(tgt, ctx, None)
                disps, T_pred, _ = model.predict_geometry(net_tgt, net_ctx, None, None)
                depth = model.depth_from_disp(disps[0])[0, 0]  # the scale-0 depth
                ratio = depth_scale(depth, world, t)
                truth = scaled(true_vectors(world, t).float(), STEP, ratio)
                pred = transform_to_pose_vec(T_pred[0])
                for i, (_, make) in enumerate(MODEL_VARIANTS):
                    T = pose_vec_to_transform(make(pred, truth))[None]
                    totals[i] += float(model.objective(tgt, ctx, K, disps, T)[0].photometric)
            predicted.append(pred[1].numpy())
            true.append(truth[1].numpy())
            count += 1
    return {"losses": (totals / count).tolist(), "predicted": np.stack(predicted),
            "true": np.stack(true)}  # fmt: skip


def turn_statistics(predicted: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """Yaw gain and correlation; correlation of the sideways direction of travel
    (tx / |t|) with the true yaw, predicted and true; over (N, 6) pose vectors."""

    def direction(v: np.ndarray) -> np.ndarray:
        return v[:, 0] / np.linalg.norm(v[:, :3], axis=1)

    yaw = true[:, YAW]
    return {
        "yaw_gain": float(np.polyfit(yaw, predicted[:, YAW], 1)[0]),
        "yaw_corr": float(np.corrcoef(yaw, predicted[:, YAW])[0, 1]),
        "median_abs_yaw_deg_true": float(np.degrees(np.median(np.abs(yaw)))),
        "median_abs_yaw_deg_predicted": float(np.degrees(np.median(np.abs(predicted[:, YAW])))),
        "sideways_vs_yaw_corr_true": float(np.corrcoef(direction(true), yaw)[0, 1]),
        "sideways_vs_yaw_corr_predicted": float(np.corrcoef(direction(predicted), yaw)[0, 1]),
    }


def relative(values: list[float], scales: tuple[float, ...]) -> str:
    base = values[scales.index(1.0)]
    return ", ".join(f"{s}: {v / base:.3f}" for s, v in zip(scales, values, strict=True))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="benchmark objective-scan", description=__doc__,
                                formatter_class=cli.HelpFormatter)  # fmt: skip
    p.add_argument("--name", required=True)
    p.add_argument("--checkpoint", help="a trained model's checkpoint folder or file")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="KEY=VALUE")
    p.add_argument("--config", dest="configs", action="append", default=[],
                   help="TOML files over the cpu preset (without --checkpoint)")  # fmt: skip
    p.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's)")
    p.add_argument("--every", type=int, default=5, help="every N-th validation frame a target")
    args = p.parse_args(argv)
    if args.checkpoint and (args.configs or args.overrides):
        p.error("--config and --set shape a fresh objective; a checkpoint brings its own")
    tune_cpu_runtime()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.checkpoint:
        model, cfg = load_model(args.checkpoint)
    else:
        cfg = load_config("cpu", paths=args.configs, overrides=args.overrides)
        model = build_sfm_model(cfg).eval()
    W, H = cfg.data.width, cfg.data.height
    worlds = render_worlds(VAL_PATHS, VAL_SEED, len(VAL_PATHS), VAL_FRAMES, W, H)
    record: dict = {"name": args.name, "argv": argv or sys.argv[1:], "size": [W, H],
                    "pixels_per_degree": float(worlds[0].K[0, 0] * np.pi / 180)}  # fmt: skip
    print(f"{args.name}: {W}x{H}, {record['pixels_per_degree']:.2f} px per degree")
    if args.checkpoint:
        scan = scan_model(model, worlds, args.every)
        stats = turn_statistics(scan["predicted"], scan["true"])
        record |= {"model_depth": dict(zip((n for n, _ in MODEL_VARIANTS), scan["losses"],
                                           strict=True)), "turns": stats}  # fmt: skip
        base = scan["losses"][0]
        for (name, _), value in zip(MODEL_VARIANTS, scan["losses"], strict=True):
            print(f"  {name:26s} {value / base:.3f} of the predicted motions' loss")
        print("  " + ", ".join(f"{k} {v:.3f}" for k, v in stats.items()))
    else:
        scan = scan_true_depth(model, worlds, args.every)
        record["true_depth"] = {"yaw_scales": YAW_SCALES, "step_scales": STEP_SCALES, **scan}
        print(f"  true depth, yaw scaled ({relative(scan['yaw'], YAW_SCALES)})")
        print(f"  true depth, step scaled ({relative(scan['step'], STEP_SCALES)})")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{args.name}.json").write_text(json.dumps(record, indent=1, default=float))
    return 0
