"""A supervised probe of a pose-net tower: given the true motions, does it learn to measure
the motion between its two frames, and how soon?

    python jobs/benchmark.py tower-probe --name NAME [--steps 3000] [--set pose_net.KEY=VALUE ...]
        [--config FILE.toml] [--batch 8] [--lr 1e-3] [--train-worlds 48] [--eval-every 500]
        [--seed 1] [--threads 1] [--static-fraction 0] [--depth truth|CHECKPOINT]
        [--strides 1,2] [--objective labels|photometric] [--both-towers] [--tower-terms]

The self-supervised probe (``python jobs/benchmark.py probe``) needs about an hour for 2000
steps and mixes the question with the depth net's own learning. This one trains the RGB tower
alone (the ``cpu`` preset's ``pose_net`` with the overrides, RGB-only) on pairs of the learning
benchmark's training worlds, ``(I_t, I_t+k)`` with the stride k of 1 or 2 drawn per pair (so
the first image does not fix the step; ``--strides`` draws from others) and a whole-pair
mirror with probability 0.5, against the true motion ``T_second_first``: an L1 loss on each
pose component, divided by its standard deviation over the training pairs. It has labels the
product never has, so it bounds how fast a tower can learn to compare, not what
self-supervision reaches. Every
``--eval-every`` steps it scores on the validation worlds (``learning_worlds``; the test
worlds are never touched): static share (truth 0), stride-2 ratio (truth about 2), yaw gain
and correlation, step-length correlation. The record goes to ``data/probe/NAME.json``.
``--static-fraction F``: that share of the training pairs is a frame with itself, whose truth
is the identity (the standard deviations stay those of the moving pairs); the static share
then scores what the probe trains, and the stride-2 ratio is the evidence of comparison.

``--depth truth`` or ``--depth CHECKPOINT`` trains the two-stream pose net's **depth tower**
alone (with its head) the same way, on the pairs' depth-stream inputs instead of their images:
made from the rendered depth (``truth``: normalised inverse depth, the sky at
``SKY_DEPTH_M``) or from a trained model's depth net, exactly as that model feeds its depth
tower. Whether the tower measures the step from the true depth, and from the model's, says
whether its input or the depth net's consistency from frame to frame is what it lacks.

``--both-towers`` (with ``--depth``) trains the whole two-stream pose net instead, its two
towers fused as ``pose_net.fusion`` says (mean by default), on the images and the depth
inputs together, and scores the fused answer and each tower's own (``rgb_tower/...``,
``depth_tower/...``): whether the depth tower still learns when the RGB tower learns beside
it separates the co-training from the depth's quality.

``--tower-terms`` (with ``--both-towers``) adds each tower's own answer to the loss, scored as
the fused one is, beside the fused answer's (the probe's twin of
``loss.tower_photometric_weight`` at 1): whether the depth tower then learns beside the RGB
tower asks whether that remedy of the fusion works given time and a true depth.

``--objective photometric`` replaces the labels by the training objective's photometric term
with the **true depth**: the second frame is warped into the first with the tower's answer and
the rendered depth of the first, and the loss is SSIM + L1 with the auto-mask over every
pixel, as training scores a sample (a pixel that leaves the second image samples its border;
one source, so no minimum over sources). The tower is then taught by
what self-supervision gives it, with the depth net's errors taken out: if it still answers a
constant, the objective cannot teach that tower at this size; if it learns, what stops it in
training is the model's depth or the co-training.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np
import torch
from torch import nn

from models.depth_net import normalize_image
from models.geometry import (
    flip_intrinsics,
    mirror_pose_vec,
    pose_vec_to_transform,
    transform_to_pose_vec,
    warp_image,
)
from models.losses import multiscale_loss
from models.pose_net import PoseNet, depth_stream_input
from pipeline.benchmarks.objective_scan import SKY_DEPTH_M, true_depth
from pipeline.benchmarks.probe import (
    World,
    frame_tensor,
    probe_parser,
    probe_worlds,
    record_evaluation,
    strides_arg,
)
from pipeline.benchmarks.world_truth import true_pair_motions
from pipeline.build import build_pose_net
from pipeline.config import TrainConfig, load_config, to_flat_dict
from pipeline.inference import load_model
from pipeline.metrics.diagnostics import (
    motion_correlations,
    static_pair_shares,
    stride2_step_ratios,
)
from pipeline.runtime import tune_cpu_runtime
from pipeline.trajectory import chain_relative_transforms

STRIDES = (1, 2)  # the default strides of the training pairs (``--strides``)
MIRROR_PROBABILITY = 0.5
# The regressed target is the pose vector with its translation in these units of metres, so
# that a tower's output (scaled by POSE_OUTPUT_SCALE) starts near the targets' size.
TRANSLATION_UNIT_M = 20.0
STD_PAIRS = 4000  # training pairs drawn once for each component's standard deviation
EVAL_BATCH = 64
OBJECTIVES = ("labels", "photometric")


def true_motions(world: World, first: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(M, 6) pose vectors of ``T_second_first`` for the pairs (first, first + k), translation
    in ``TRANSLATION_UNIT_M``."""
    vec = transform_to_pose_vec(true_pair_motions(world, first, first + k)).numpy()
    vec[:, :3] /= TRANSLATION_UNIT_M
    return vec.astype(np.float32)


def images(frames: np.ndarray) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) network-normalised float."""
    return normalize_image(frame_tensor(frames))


def depth_maps(maps: np.ndarray) -> torch.Tensor:
    """(N, H, W, 1) float32 depth-stream inputs (a depth world's frames) -> (N, 1, H, W)."""
    return torch.from_numpy(maps).movedim(-1, -3)


def true_depth_inputs(world: World) -> np.ndarray:
    """(F, H, W, 1) the depth tower's input from the rendered depth: normalised inverse
    depth (``depth_stream_input``), the sky at ``SKY_DEPTH_M``."""
    depth = torch.cat([true_depth(world, t) for t in range(len(world.depth))])  # (F, 1, H, W)
    inv = 1.0 / depth
    maps = depth_stream_input(inv, representation="normalized_inv_depth", inv_depth=inv,
                              depth_cap=SKY_DEPTH_M)  # fmt: skip
    return maps.movedim(1, -1).numpy().astype(np.float32)


def model_depth_inputs(model, world: World) -> np.ndarray:
    """(F, H, W, 1) the depth tower's input as a trained model makes it from each frame."""
    frames = frame_tensor(world.frames)
    with torch.no_grad():
        maps = [model.depth_stream(model.depth_net(frames[i : i + EVAL_BATCH])[0])
                for i in range(0, len(frames), EVAL_BATCH)]  # fmt: skip
    return torch.cat(maps).movedim(1, -1).numpy().astype(np.float32)


def depth_worlds(worlds: list[World], source: str, cfg: TrainConfig) -> list[World]:
    """The worlds with their frames replaced by the depth tower's inputs from ``source``:
    ``"truth"`` or a trained model's checkpoint (at the worlds' size)."""
    if source == "truth":
        if cfg.pose_net.depth_input != "normalized_inv_depth":
            raise ValueError(
                "--depth truth makes normalised inverse depth; "
                f"pose_net.depth_input is {cfg.pose_net.depth_input}"
            )
        make = true_depth_inputs
    else:
        model, trained = load_model(source)
        size = (trained.data.width, trained.data.height)
        if size != (cfg.data.width, cfg.data.height):
            raise ValueError(f"{source}: trained at {size}, the probe's worlds are "
                             f"{(cfg.data.width, cfg.data.height)}")  # fmt: skip
        make = lambda world: model_depth_inputs(model, world)  # noqa: E731
    return [dataclasses.replace(w, frames=make(w)) for w in worlds]


class DepthTowerAlone(nn.Module):
    """A two-stream pose net's depth tower and head as a pair regressor:
    (B, 1, H, W) x 2 depth-stream inputs -> (B, 6) (``PoseNet.depth_tower_prediction``)."""

    def __init__(self, net: PoseNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        return self.net.depth_tower_prediction(first, second)


def combined_worlds(rgb: list[World], depth: list[World]) -> list[World]:
    """The worlds with frames (F, H, W, 4): the network-normalised image and the depth
    input, for ``BothTowers``."""
    return [dataclasses.replace(d, frames=np.concatenate(
                [images(r.frames).movedim(1, -1).numpy(), d.frames], axis=-1))
            for r, d in zip(rgb, depth, strict=True)]  # fmt: skip


class BothTowers(nn.Module):
    """The two-stream pose net as a pair regressor of (B, 4, H, W) inputs (image channels,
    then the depth input): its fused answer, or one tower's own (``tower``)."""

    def __init__(self, net: PoseNet, tower: str | None = None) -> None:
        super().__init__()
        self.net, self.tower = net, tower

    def forward(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        towers = self.towers(first, second)
        return self.net.fuse(towers) if self.tower is None else towers[self.tower]

    def towers(self, first: torch.Tensor, second: torch.Tensor) -> dict[str, torch.Tensor]:
        """Each tower's own (B, 6) answer (``PoseNet.tower_predictions``)."""
        parts = (first[:, :3], second[:, :3], first[:, 3:], second[:, 3:])
        return self.net.tower_predictions(*parts)


def evaluate_towers(net: BothTowers, worlds: list[World]) -> dict[str, float]:
    """``evaluate`` of the fused answer, and of each tower's as ``TOWER/metric``."""
    metrics = evaluate(net, worlds, depth_maps)
    for tower in ("rgb", "depth"):
        one = evaluate(BothTowers(net.net, tower), worlds, depth_maps)
        metrics |= {f"{tower}_tower/{key}": value for key, value in one.items()}
    return metrics


def draw_pair(worlds: list[World], rng: np.random.Generator, static_fraction: float = 0.0,
              strides: tuple[int, ...] = STRIDES) -> tuple[int, int, int]:  # fmt: skip
    """A training pair (world index, t, k): frames t and t + k of ``worlds[index]``, the
    stride k drawn from ``strides``, or 0 (a static pair) with probability
    ``static_fraction``."""
    index = int(rng.integers(len(worlds)))
    k = int(rng.choice(strides))
    t = int(rng.integers(0, len(worlds[index].frames) - k))
    if static_fraction > 0 and rng.random() < static_fraction:
        k = 0
    return index, t, k


@dataclasses.dataclass
class PairBatch:
    """A training batch of pairs, mirrored as drawn: the tower inputs, the true motion and,
    for the photometric objective, the images, the first frame's true depth and intrinsics."""

    first: torch.Tensor  # (B, C, H, W) tower input of the first frame
    second: torch.Tensor  # (B, C, H, W)
    target: torch.Tensor  # (B, 6) true T_second_first, translation in TRANSLATION_UNIT_M
    rgb_first: torch.Tensor  # (B, 3, H, W) in [0, 1]
    rgb_second: torch.Tensor  # (B, 3, H, W)
    depth_first: torch.Tensor  # (B, 1, H, W) metres, the sky at SKY_DEPTH_M
    K: torch.Tensor  # (B, 3, 3) at the images' size, flipped for mirrored pairs
    mirrored: torch.Tensor  # (B,) bool


def draw_pairs(worlds: list[World], batch: int, rng: np.random.Generator,
               static_fraction: float = 0.0, to_input=images,
               strides: tuple[int, ...] = STRIDES, rgb_worlds: list[World] | None = None,
               ) -> PairBatch:  # fmt: skip
    """``batch`` pairs in worlds drawn per pair, each mirrored with ``MIRROR_PROBABILITY``;
    ``to_input`` makes the network input of stacked frames (``images`` or ``depth_maps``).
    ``rgb_worlds``: the same worlds with their images, where ``worlds`` hold depth inputs."""
    rgb_worlds = rgb_worlds or worlds
    picks = [draw_pair(worlds, rng, static_fraction, strides) for _ in range(batch)]

    def stacked(source: list[World], offset: int) -> np.ndarray:
        return np.stack([source[w].frames[t + offset * k] for w, t, k in picks])

    first, second = to_input(stacked(worlds, 0)), to_input(stacked(worlds, 1))
    target = torch.from_numpy(np.stack([true_motions(worlds[w], np.array([t]), np.array([k]))[0]
                                        for w, t, k in picks]))  # fmt: skip
    rgb_first, rgb_second = (frame_tensor(stacked(rgb_worlds, o)) for o in (0, 1))
    depth_first = torch.cat([true_depth(rgb_worlds[w], t) for w, t, _ in picks])
    K = torch.from_numpy(np.stack([rgb_worlds[w].K for w, _, _ in picks])).float()
    mirror = torch.from_numpy(rng.random(batch) < MIRROR_PROBABILITY)
    for x in (first, second, rgb_first, rgb_second, depth_first):
        x[mirror] = x[mirror].flip(-1)
    target[mirror] = mirror_pose_vec(target[mirror])
    K[mirror] = flip_intrinsics(K[mirror], rgb_first.shape[-1])
    return PairBatch(first, second, target, rgb_first, rgb_second, depth_first, K, mirror)


def photometric_loss(answer: torch.Tensor, pairs: PairBatch, ssim_weight: float,
                     automask: bool) -> torch.Tensor:  # fmt: skip
    """The objective's photometric term of the tower's (B, 6) ``answer`` (translation in
    ``TRANSLATION_UNIT_M``): the second frame warped into the first with the true depth."""
    vec = torch.cat([answer[:, :3] * TRANSLATION_UNIT_M, answer[:, 3:]], dim=1)
    # Every pixel counts, as in training for a sample whose sources are not averaged.
    warped, _ = warp_image(pairs.rgb_second, pairs.depth_first, pose_vec_to_transform(vec),
                           pairs.K)  # fmt: skip
    terms = multiscale_loss(pairs.rgb_first, pairs.rgb_second[:, None], [warped[:, None]],
                            [1.0 / pairs.depth_first], ssim_weight=ssim_weight,
                            smoothness_weight=0.0, automask=automask,
                            min_over_sources=True)  # fmt: skip
    return terms.photometric


def component_std(worlds: list[World], rng: np.random.Generator,
                  strides: tuple[int, ...] = STRIDES) -> torch.Tensor:  # fmt: skip
    """(6,) standard deviation of each target component over ``STD_PAIRS`` training pairs."""
    rows = []
    for _ in range(STD_PAIRS):
        w, t, k = draw_pair(worlds, rng, strides=strides)
        rows.append(true_motions(worlds[w], np.array([t]), np.array([k]))[0])
    return torch.from_numpy(np.stack(rows).std(axis=0)).clamp(min=1e-6)


def predict(net: nn.Module, world: World, first: np.ndarray, second: np.ndarray,
            to_input=images) -> np.ndarray:  # fmt: skip
    """(M, 4, 4) predicted ``T_second_first`` in metres for frame index pairs (M,)."""
    out = []
    with torch.no_grad():
        for i in range(0, len(first), EVAL_BATCH):
            a, b = first[i : i + EVAL_BATCH], second[i : i + EVAL_BATCH]
            out.append(net(to_input(world.frames[a]), to_input(world.frames[b])))
    vec = torch.cat(out).double()
    vec[:, :3] *= TRANSLATION_UNIT_M
    return pose_vec_to_transform(vec).numpy()


def evaluate(net: nn.Module, worlds: list[World], to_input=images) -> dict[str, float]:
    """Mean over the worlds of the comparison diagnostics."""
    net.eval()
    rows = []
    for world in worlds:
        t = np.arange(len(world.frames) - 2)
        moving = predict(net, world, t, t + 1, to_input)
        metrics = static_pair_shares(predict(net, world, t, t, to_input), moving)
        metrics |= stride2_step_ratios(predict(net, world, t, t + 2, to_input), moving,
                                       world.poses)  # fmt: skip
        chained = chain_relative_transforms(moving)  # (F - 1, 4, 4) T_world_cam
        metrics |= motion_correlations(world.poses[: len(chained)], chained)
        rows.append(metrics)
    net.train()
    return {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}


SHOWN = (("static_t_share", "static"), ("stride2_step_ratio", "stride2"), ("yaw_gain", "yaw gain"),
         ("yaw_corr", "yaw corr"), ("step_corr", "step corr"))  # fmt: skip
SHOWN_TOWERS = SHOWN + tuple((f"{tower}_tower/{key}", f"{tower} {label}")
                             for tower in ("rgb", "depth") for key, label in SHOWN[:3])  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = probe_parser("benchmark tower-probe", __doc__, steps=3000, threads=1)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3, help="Adam, constant")
    p.add_argument("--static-fraction", type=float, default=0.0,
                   help="share of training pairs that are a frame with itself")  # fmt: skip
    p.add_argument(
        "--depth",
        metavar="truth|CHECKPOINT",
        default="",
        help="train the depth tower on depth-stream inputs from this source",
    )
    p.add_argument("--strides", type=strides_arg, default=STRIDES,
                   help="the training pairs' strides, drawn uniformly (default: 1,2)")  # fmt: skip
    p.add_argument("--objective", choices=OBJECTIVES, default="labels",
                   help="labels: L1 on the true motion; photometric: the objective's "
                   "photometric term with the true depth")  # fmt: skip
    p.add_argument("--both-towers", action="store_true",
                   help="with --depth: train the whole two-stream net, towers fused")  # fmt: skip
    p.add_argument("--tower-terms", action="store_true",
                   help="with --both-towers: each tower's own answer in the loss too")  # fmt: skip
    args = p.parse_args(argv)
    if args.tower_terms and not args.both_towers:
        p.error("--tower-terms needs --both-towers")
    if args.both_towers and not args.depth:
        p.error("--both-towers needs --depth truth|CHECKPOINT (the depth tower's input)")
    if min(args.strides) < 1:
        p.error(f"--strides must be >= 1 (a static pair is --static-fraction), got {args.strides}")
    if not 0.0 <= args.static_fraction < 1.0:
        p.error(f"--static-fraction must be in [0, 1), got {args.static_fraction}")
    tune_cpu_runtime()
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_config("cpu", paths=args.configs, overrides=args.overrides)
    two_stream = bool(args.depth)  # the depth tower exists only in the two-stream net
    fusion = cfg.pose_net.fusion if args.both_towers else "mean"
    if fusion == "concat":
        p.error("--both-towers scores each tower's own answer: pose_net.fusion 'concat' has none")
    pose_cfg = dataclasses.replace(cfg.pose_net, two_stream=two_stream, fusion=fusion)
    cfg = dataclasses.replace(cfg, pose_net=pose_cfg)
    train, val = probe_worlds(args.train_worlds, cfg.data.width, cfg.data.height)
    (rgb_train, rgb_val), to_input = (train, val), images
    if args.depth:
        try:
            train, val = (depth_worlds(w, args.depth, cfg) for w in (train, val))
        except (OSError, ValueError) as error:
            p.error(str(error))
        to_input = depth_maps
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    net: nn.Module = build_pose_net(cfg)
    if args.both_towers:
        train, val = combined_worlds(rgb_train, train), combined_worlds(rgb_val, val)
        net = BothTowers(net)
    elif args.depth:
        net = DepthTowerAlone(net)
    score, shown = (evaluate_towers, SHOWN_TOWERS) if args.both_towers else (
        lambda n, worlds: evaluate(n, worlds, to_input), SHOWN)  # fmt: skip
    optimizer = torch.optim.Adam(net.parameters(), lr=args.lr)  # the unused tower gets no grad
    std = component_std(train, rng, args.strides)
    pose = {k: v for k, v in to_flat_dict(cfg).items() if k.startswith("pose_net.")}
    record = {"name": args.name, "argv": argv or sys.argv[1:], "pose_net": pose,
              "evaluations": []}  # fmt: skip
    started, losses = time.monotonic(), []
    for step in range(1, args.steps + 1):
        pairs = draw_pairs(train, args.batch, rng, args.static_fraction, to_input, args.strides,
                           rgb_train)  # fmt: skip
        if args.tower_terms:
            towers = net.towers(pairs.first, pairs.second)
            answers = [net.net.fuse(towers), towers["rgb"], towers["depth"]]
        else:
            answers = [net(pairs.first, pairs.second)]
        if args.objective == "photometric":
            losses_now = [photometric_loss(a, pairs, cfg.loss.ssim_weight, cfg.loss.automask)
                          for a in answers]  # fmt: skip
        else:
            losses_now = [((a - pairs.target).abs() / std).mean() for a in answers]
        loss = torch.stack(losses_now).sum()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
        if step % args.eval_every == 0 or step == args.steps:
            record_evaluation(record, score(net, val), step=step, started=started,
                              losses=losses, shown=shown)  # fmt: skip
    return 0
