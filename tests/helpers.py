"""Test helpers: intrinsics and procedurally textured images (no data files needed)."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listened on a moment ago."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


LOCAL_INFRA = Path(__file__).resolve().parents[1] / "infra" / "local"


def run_local_script(name: str, *args: str, env: dict[str, str] | None = None) -> str:
    """Run ``infra/local/<name>`` with this Python; its stdout, or fail with its output."""
    result = subprocess.run(
        [sys.executable, str(LOCAL_INFRA / name), *args],
        capture_output=True, text=True, timeout=200, check=False, env=env,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def make_K(
    height: int, width: int, batch: int = 1, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """(B, 3, 3) pinhole intrinsics, KITTI-like field of view, slightly off-centre."""
    K = torch.tensor(
        [
            [0.58 * width, 0.0, 0.5 * width - 0.3],
            [0.0, 1.92 * height, 0.5 * height + 0.2],
            [0.0, 0.0, 1.0],
        ],
        dtype=dtype,
    )
    return K.expand(batch, 3, 3).clone()


def smooth_texture(
    height: int, width: int, *, seed: int = 0, octaves: int = 4, channels: int = 3
) -> np.ndarray:
    """(H, W, C) float32 in [0, 1]: band-limited multi-octave value noise.

    Smooth enough that bilinear interpolation is accurate to ~1e-3, textured enough that
    every pixel has a gradient (what the photometric loss needs).
    """
    rng = np.random.default_rng(seed)
    image = np.zeros((height, width, channels), np.float64)
    ys = np.linspace(0.0, 1.0, height)[:, None]
    xs = np.linspace(0.0, 1.0, width)[None, :]
    for octave in range(octaves):
        frequency = 2.0 * 2**octave
        amplitude = 0.5**octave
        for c in range(channels):
            for _ in range(3):
                fx, fy = rng.uniform(-frequency, frequency, 2)
                phase = rng.uniform(0, 2 * np.pi)
                image[..., c] += amplitude * np.sin(2 * np.pi * (fx * xs + fy * ys) + phase)
    image -= image.min(axis=(0, 1))
    image /= image.max(axis=(0, 1))
    return (0.1 + 0.8 * image).astype(np.float32)


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """(H, W, C) numpy -> (1, C, H, W) torch."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).unsqueeze(0)


WALL_DEPTH_M = 12.0
CAMERA_HEIGHT_M = 1.5


def _surface_texture(a: np.ndarray, b: np.ndarray, seed: int) -> np.ndarray:
    """(..., 3) smooth colour texture evaluated analytically at surface coordinates (a, b)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((*a.shape, 3))
    for channel in range(3):
        for frequency in (0.4, 0.9, 2.0):
            for _ in range(2):
                fa, fb = rng.uniform(-frequency, frequency, 2)
                out[..., channel] += (
                    np.sin(2 * np.pi * (fa * a + fb * b) + rng.uniform(0, 2 * np.pi)) / frequency
                )
    return 0.5 + 0.12 * out


def render_wall_and_ground(
    height: int, width: int, K: np.ndarray, T_world_cam: np.ndarray, *, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast a textured wall (z = 12 m) and ground (y = +1.5 m, y points down).

    Every pixel's colour is evaluated analytically at its exact hit point, so images of the
    same world from different poses agree exactly where our warp should make them agree;
    nothing here shares code with ``models.geometry``.

    Args:
        K: (3, 3) intrinsics; T_world_cam: (4, 4) camera-to-world pose.

    Returns:
        image (H, W, 3) float32 in [0, 1] and z-depth (H, W) float32.
    """
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays_cam = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # (H, W, 3), z = 1
    R, origin = T_world_cam[:3, :3], T_world_cam[:3, 3]
    rays = rays_cam @ R.T  # world directions
    with np.errstate(divide="ignore", invalid="ignore"):
        s_wall = (WALL_DEPTH_M - origin[2]) / rays[..., 2]
        s_ground = (CAMERA_HEIGHT_M - origin[1]) / rays[..., 1]
    s_wall = np.where(s_wall > 0, s_wall, np.inf)
    s_ground = np.where(s_ground > 0, s_ground, np.inf)
    hit_ground = s_ground < s_wall
    s = np.minimum(s_wall, s_ground)
    points = origin + s[..., None] * rays
    wall = _surface_texture(points[..., 0], points[..., 1], seed)
    ground = _surface_texture(points[..., 0], points[..., 2], seed + 1)
    image = np.where(hit_ground[..., None], ground, wall).clip(0, 1)
    depth = s  # rays_cam has z = 1, so the ray parameter is the z-depth
    return image.astype(np.float32), depth.astype(np.float32)


def wall_and_ground_triplet(
    height: int, width: int, *, step_m: float = 0.6, seed: int = 0
) -> dict[str, torch.Tensor]:
    """A (t-1, t, t+1) sample of a camera driving forward with a slight yaw.

    Returns:
        rgb_tgt (1, 3, H, W), rgb_ctx (1, 2, 3, H, W) in offset order (-1, +1), K (1, 3, 3),
        depth_tgt (1, 1, H, W) and the true T_ctx_tgt (1, 2, 4, 4).
    """
    K = make_K(height, width, dtype=torch.float64)[0].numpy()

    def pose(k: int) -> np.ndarray:
        yaw = 0.02 * k
        T = np.eye(4)
        T[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
        T[:3, 3] = [0.1 * k, 0.0, step_m * k]
        return T

    frames = {k: render_wall_and_ground(height, width, K, pose(k), seed=seed) for k in (-1, 0, 1)}
    T_ctx_tgt = np.stack([np.linalg.inv(pose(k)) @ pose(0) for k in (-1, 1)])
    return {
        "rgb_tgt": to_tensor(frames[0][0]),
        "rgb_ctx": torch.stack([to_tensor(frames[k][0]) for k in (-1, 1)], dim=1),
        "K": torch.from_numpy(K).float().unsqueeze(0),
        "depth_tgt": torch.from_numpy(frames[0][1])[None, None],
        "T_ctx_tgt": torch.from_numpy(T_ctx_tgt).float().unsqueeze(0),
    }


def tiny_batch() -> dict[str, torch.Tensor]:
    """A random 2-sample batch at ``TINY_MODEL``'s 48x32 size, with both context frames."""
    return {
        "rgb_tgt": torch.rand(2, 3, 32, 48),
        "rgb_ctx": torch.rand(2, 2, 3, 32, 48),
        "K": make_K(32, 48, 2),
    }


def twin_models(config, twin_config):
    """Two SfM models built from two configs, the second with the first's weights: a term
    or augmentation that one config adds shows as the only difference between them."""
    from pipeline.build import build_sfm_model

    model, twin = build_sfm_model(config), build_sfm_model(twin_config)
    twin.load_state_dict(model.state_dict())
    return model, twin


def training_twins(config, twin_config, sample: dict[str, torch.Tensor]):
    """The training forward of ``twin_models(config, twin_config)`` on ``sample``, the twin's
    without gradients, with the same augmentation draws: (model, its output, twin's output)."""
    model, twin = twin_models(config, twin_config)
    model.train(), twin.train()
    tgt, ctx, K = sample["rgb_tgt"], sample["rgb_ctx"], sample["K"]
    out = model(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        expected = twin(tgt, ctx, K, generator=torch.Generator().manual_seed(0))
    return model, out, expected


def quiet_config(*overrides: str):
    """The cpu preset at quarter width without any random augmentation of the pose inputs,
    so a training forward can be recomputed."""
    from pipeline.config import load_config

    return load_config("cpu", overrides=[
        "depth_net.width_mult=0.25", "pose_net.width_mult=0.25", "augment.mirror_probability=0",
        "augment.noise_patches.enabled=false", "augment.color_jitter.enabled=false", *overrides,
    ])  # fmt: skip


TINY_MODEL = [
    "data.height=32",
    "data.width=48",
    "depth_net.width_mult=0.25",
    "pose_net.width_mult=0.25",
]


def tiny_checkpoint(folder, overrides=(), *, seed=0, average_seed=None):
    """A checkpoint folder of an untrained 48x32 quarter-width model (fast to run).

    ``seed``: of the trained weights. ``average_seed``: also store a weight average, whose
    weights are another untrained model's (drawn with that seed), so that which of the two
    a reader loads shows in its outputs.
    """
    from pipeline.averaging import WeightAverage
    from pipeline.build import build_optimizer, build_scheduler, build_sfm_model
    from pipeline.checkpoint import TrainState, save_checkpoint
    from pipeline.config import load_config

    cfg = load_config("cpu", overrides=[*TINY_MODEL, *overrides])
    average = None
    if average_seed is not None:
        torch.manual_seed(average_seed)
        average = WeightAverage(build_sfm_model(cfg), decay=0.9)
    torch.manual_seed(seed)
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    save_checkpoint(
        folder,
        model=model,
        optimizer=optimizer,
        scheduler=build_scheduler(cfg, optimizer, steps_per_epoch=1),
        state=TrainState(step=3),
        cfg=cfg,
        average=average,
    )
    return folder


def gloo_rank_gradients(rank: int, world: int, port: int, allreduce: str, results) -> None:
    """One DDP backward of a 1-weight linear model on ``world`` gloo ranks (spawned processes).

    Rank r's loss makes its local gradient ``1 + r + 1/3`` for every weight; puts ``(rank,
    gradient after DDP, whether a compression hook was registered)`` on ``results``.
    """
    import os

    from pipeline.train_loop import set_grad_allreduce

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.distributed.init_process_group("gloo", rank=rank, world_size=world)
    try:
        model = torch.nn.Linear(8, 1, bias=False)
        ddp = torch.nn.parallel.DistributedDataParallel(model)
        hooked = set_grad_allreduce(ddp, allreduce)
        ddp(torch.full((1, 8), 1.0 + rank + 1.0 / 3.0)).sum().backward()
        # A list, not a tensor: a tensor would travel as a shared-memory handle that dies with
        # this process before the parent has read it.
        results.put((rank, model.weight.grad.tolist(), hooked))
    finally:
        torch.distributed.destroy_process_group()


# Ground-truth trajectories and per-sample records (pipeline.validation) --------------------

Samples = tuple[list[str], list[tuple[int, int, int]], np.ndarray, list[np.ndarray]]


def yawing_curve(num_frames: int, *, seed: int = 0) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses: forward along a curve, yawing about y, some bumps."""
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (num_frames, 1, 1))
    heading = np.cumsum(rng.uniform(-0.05, 0.05, num_frames))
    position = np.zeros(3)
    for i, angle in enumerate(heading):
        c, s = math.cos(angle), math.sin(angle)
        poses[i, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        position = position + rng.uniform(0.5, 1.5) * np.array([s, 0.0, c])
        position[1] = 0.05 * math.sin(0.3 * i)
        poses[i, :3, 3] = position
    return poses


def samples_of(
    session: str, gt: np.ndarray, targets: Sequence[int], frames: Sequence[int] | None = None
) -> Samples:
    """Per-sample records of ``targets`` (positions in ``gt``): exact predicted motion.

    ``frames`` are the frame indices of ``gt``'s rows (default 0..N-1; not contiguous after
    dedup).
    """
    frames = list(range(len(gt))) if frames is None else list(frames)
    sessions, indices, motions, poses = [], [], [], []
    for t in targets:
        sessions.append(session)
        indices.append((frames[t - 1], frames[t], frames[t + 1]))
        motions.append(np.linalg.inv(gt[t + 1]) @ gt[t])
        poses.append(gt[t - 1 : t + 2].copy())
    return sessions, indices, np.stack(motions), poses


def bending_world():
    """A probe ``World``: 12 rendered frames at 64x64 along the KITTI 07 path where it bends
    (frames 25-36, 3.4 deg a frame), with the rendered depth and the true poses."""
    from ingest.synthetic import make_sequence, render_sequence
    from pipeline.benchmarks.learning_worlds import world_config
    from pipeline.benchmarks.probe import World

    sequence = make_sequence(world_config(("07",), 3, 1, 12, start=25, width=64, height=64), 0)
    rendered = list(render_sequence(sequence))
    return World(np.stack([f.rgb for f in rendered]), [],
                 np.stack([f.depth for f in rendered]).astype(np.float32),
                 sequence.path.poses, sequence.camera.K.astype(np.float32))  # fmt: skip
