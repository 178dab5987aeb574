"""Training-step benchmark: time and memory of one step, and what the warp + loss cost.

Per preset, in a fresh process (so peak RSS belongs to that preset alone), on random images
of the preset's size and batch, with the preset's augmentation, measured side by side:

- ``step``: the real training step (jitter, 3 depth passes, 2 pose passes, noise patches,
  warp at 4 scales, loss, backward, Adam step);
- ``networks``: the same depth and pose passes and the optimizer step, with a negligible
  surrogate loss, so backward runs through exactly the networks' graph;
- ``warp + loss``: ``SfMModel.objective`` on leaf tensors of the step's disparities and
  transforms, forward and backward: the part of the step outside both networks.

Medians over ``repeats`` steps after one warm-up step.
"""

from __future__ import annotations

import multiprocessing
import resource
from typing import Any

import torch

from models.depth_net import normalize_image
from pipeline.benchmarks.common import median_seconds, random_batch
from pipeline.build import build_optimizer, build_sfm_model
from pipeline.config import load_config
from pipeline.runtime import tune_cpu_runtime
from pipeline.train_loop import train_step


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


# Untimed steps first: the heap grows and oneDNN picks kernels during the first steps.
WARMUP_STEPS = 2


def _measure(preset: str, repeats: int, tuned_runtime: bool) -> dict[str, Any]:
    if tuned_runtime and not all(tune_cpu_runtime().values()):
        raise RuntimeError("could not tune the CPU runtime (not glibc? not x86?)")
    torch.manual_seed(0)
    cfg = load_config(preset)
    model = build_sfm_model(cfg)
    model.train()
    optimizer = build_optimizer(cfg, model)
    B, H, W = cfg.optim.batch_size, cfg.data.height, cfg.data.width
    N = len(cfg.data.context_offsets)
    batch = random_batch(cfg)
    tgt, ctx, K = batch["rgb_tgt"], batch["rgb_ctx"], batch["K"]
    generator = torch.Generator().manual_seed(0)
    baseline_mb = _rss_mb()

    def step() -> None:
        train_step(model, optimizer, batch, generator=generator)

    def networks() -> None:
        disps = model.depth_net(tgt)
        ctx_depth: list[torch.Tensor | None] = [None] * N
        if model.pose_net.two_stream:
            with torch.set_grad_enabled(not model.pose_inputs.detach_depth):
                flat = model.depth_net(ctx.reshape(B * N, 3, H, W))[0]
            ctx_depth = list(flat.reshape(B, N, 1, H, W).unbind(1))
        depth_tgt = disps[0].detach() if model.pose_inputs.detach_depth else disps[0]
        poses = [
            model.pose_net(
                normalize_image(tgt),
                normalize_image(ctx[:, i]),
                depth_tgt if d is not None else None,
                d,
            )
            for i, d in enumerate(ctx_depth)
        ]
        surrogate = sum(d.mean() for d in disps) + sum(p.sum() for p in poses)
        optimizer.zero_grad(set_to_none=True)
        surrogate.backward()
        optimizer.step()

    with torch.no_grad():
        disps_ref = model.depth_net(tgt)
    T_ref = torch.eye(4).expand(B, N, 4, 4).clone()
    T_ref[..., 2, 3] = 0.05  # a little forward motion, so the warp samples real offsets

    def warp_and_loss() -> None:
        disps = [d.clone().requires_grad_() for d in disps_ref]
        T = T_ref.clone().requires_grad_()
        loss, _, _ = model.objective(tgt, ctx, K, disps, T, generator)
        loss.total.backward()

    t_step = median_seconds(step, repeats=repeats, warmup=WARMUP_STEPS)
    t_networks = median_seconds(networks, repeats=repeats, warmup=WARMUP_STEPS)
    t_warp_loss = median_seconds(warp_and_loss, repeats=repeats, warmup=WARMUP_STEPS)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "preset": preset,
        "runtime": "tuned" if tuned_runtime else "default",
        "batch": B,
        "size": f"{H}x{W}",
        "step": t_step,
        "networks": t_networks,
        "warp_loss": t_warp_loss,
        "peak_mb": peak_mb,
        "step_peak_mb": peak_mb - baseline_mb,
        "params_m": sum(p.numel() for p in model.parameters()) / 1e6,
    }


def benchmark_model(presets: list[str], repeats: int) -> str:
    """Measure each preset in its own process; return a Markdown table and verdict."""
    context = multiprocessing.get_context("spawn")
    rows = []
    for preset in presets:
        for tuned in (True, False):
            with context.Pool(1) as pool:
                rows.append(pool.apply(_measure, (preset, repeats, tuned)))
    lines = [
        "| preset | CPU runtime | batch | size | params (M) | step fwd+bwd+Adam (s) | "
        "networks only (s) | warp + loss (s) | warp + loss share | outside networks share | "
        "peak RSS (MB) | step peak above setup (MB) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['preset']} | {r['runtime']} | {r['batch']} | {r['size']} | "
            f"{r['params_m']:.1f} | {r['step']:.3f} | {r['networks']:.3f} | "
            f"{r['warp_loss']:.3f} | {r['warp_loss'] / r['step']:.1%} | "
            f"{1 - r['networks'] / r['step']:.1%} | {r['peak_mb']:.0f} | "
            f"{r['step_peak_mb']:.0f} |"
        )
    notes = [
        "",
        f"Medians of {repeats} steps after {WARMUP_STEPS} warm-up steps, each row in a fresh "
        "process, random images, the preset's augmentation on. *tuned* CPU runtime = "
        "`pipeline.runtime.tune_cpu_runtime()` (glibc keeps freed blocks instead of "
        "re-mmapping them every step; denormals flush to zero), which CPU training uses. "
        "*warp + loss share* = `SfMModel.objective` forward+backward on leaf tensors / full "
        "step; "
        "*outside networks share* = 1 - (networks-only step / full step), which also counts "
        "augmentation. Target: warp + loss under 25 % of the step at the `paper` preset.",
    ]
    for r in rows:
        if r["preset"] == "paper" and r["runtime"] == "tuned":
            share = r["warp_loss"] / r["step"]
            verdict = "met" if share < 0.25 else "NOT met"
            notes.append(
                f"\nPaper preset (tuned runtime, as training runs): warp + loss is "
                f"{share:.1%} of the step: target {verdict}."
            )
    return "\n".join(lines + notes)
