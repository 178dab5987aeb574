"""Held-out validation during training, and the picture a person wants to see of a step.

``validate`` runs the model (eval mode: no augmentation) over an exact pass of the val split
and returns the photometric objective and, when the shards carry ground truth, median-scaled
depth metrics and the pose net's 5- and 3-frame snippet ATE, all computed by the evaluation
code in ``pipeline.metrics`` (the numbers are those ``jobs/evaluate.py`` would report).

Snippet ATE needs consecutive frames, but a shard sample is one (t-1, t, t+1) snippet. Samples
of a session are chained back together: sample i is followed by the sample whose target is
sample i's *next* frame (after dedup, a session's kept frames in order). Each unbroken chain
gives a trajectory of its targets plus the last next frame, estimated by chaining the
predicted ``T_next_cur`` (``pipeline.trajectory.chain_relative_transforms``).

``sample_panel`` draws target, predicted inverse depth, the warped next frame and the
auto-mask of one sample as an (H, 4W, 3) uint8 image for mlflow.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from models.geometry import pose_vec_to_transform
from models.losses import min_reprojection, per_source_photometric_errors
from models.sfm import SfMModel
from pipeline.metrics import (
    SNIPPET_LENGTHS,
    STRAIGHT_AHEAD_STEP,
    eigen_depth_metrics,
    mean_ratio,
    snippet_ate,
    static_pair_shares,
    turn_agreement,
)
from pipeline.trajectory import chain_relative_transforms, relative_transforms

NEXT_OFFSET = 1  # the context whose motion is chained and whose warp is drawn: t+1
# Validation draws the auto-mask's tie-break noise from its own fixed stream: the numbers do
# not depend on when it runs, and training's random stream is left alone.
VALIDATION_SEED = 0
PANEL_COLORMAP = cv2.COLORMAP_MAGMA


@dataclass(frozen=True)
class ChainedTrajectory:
    """One unbroken run of consecutive samples of a session, as two (N, 4, 4) trajectories."""

    session: str
    gt: np.ndarray  # T_world_cam from the shards, (N, 4, 4)
    est: np.ndarray  # chained predictions starting at identity, (N, 4, 4)


def chain_samples(
    sessions: Sequence[str],
    frame_indices: Sequence[tuple[int, int, int]],
    T_next_cur: np.ndarray,
    poses: Sequence[np.ndarray],
) -> list[ChainedTrajectory]:
    """Rebuild trajectories from per-sample predictions and ground truth.

    Args:
        sessions: session of each sample.
        frame_indices: (t-1, t, t+1) of each sample.
        T_next_cur: (S, 4, 4) predicted motion from each target to its next frame.
        poses: (3, 4, 4) ground-truth ``T_world_cam`` of each sample's three frames.

    Returns:
        One trajectory per unbroken chain of at least one sample (N >= 2 frames).
    """
    by_session: dict[str, list[int]] = defaultdict(list)
    for index, session in enumerate(sessions):
        by_session[session].append(index)
    chains = []
    for session, members in by_session.items():
        members.sort(key=lambda i: frame_indices[i][1])
        run: list[int] = []
        for index in members:
            if run and frame_indices[run[-1]][2] != frame_indices[index][1]:
                chains.append(_chain(session, run, T_next_cur, poses))
                run = []
            run.append(index)
        chains.append(_chain(session, run, T_next_cur, poses))
    return chains


def _chain(
    session: str, run: list[int], T_next_cur: np.ndarray, poses: Sequence[np.ndarray]
) -> ChainedTrajectory:
    gt = np.stack([poses[i][1] for i in run] + [poses[run[-1]][2]])
    return ChainedTrajectory(session, gt, chain_relative_transforms(T_next_cur[run]))


def pooled_snippet_ate(chains: Iterable[ChainedTrajectory], num_frames: int) -> np.ndarray:
    """Per-snippet ATE errors (metres) of every chain long enough for ``num_frames``."""
    errors = [
        snippet_ate(chain.gt, chain.est, num_frames).errors
        for chain in chains
        if len(chain.gt) >= num_frames
    ]
    return np.concatenate(errors) if errors else np.empty(0)


def resize_depth(depth: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) prediction resized to the GT's (H, W), as Eigen's protocol does."""
    if depth.shape == shape:
        return depth
    return cv2.resize(depth, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


# The validation metric: mean over samples of the predicted inverse depth's spatial
# coefficient of variation (std / mean over the image). Scale-free, needs no ground truth.
DEPTH_VARIATION = "val_inv_depth_cv"
# Below this the depth net predicts a (nearly) spatially constant depth map. On the learning
# benchmark's validation worlds the ground truth's inverse depth has a variation of 0.71 (0.66
# at least), learned depth maps about 1.0, and the runs whose depth collapsed 0.07 while the
# pose net explained the road's image motion as a constant pitch of the camera instead.
FLAT_DEPTH_CV = 0.2


def inverse_depth_variation(depth: torch.Tensor) -> torch.Tensor:
    """(B,) spatial std / mean of the inverse of depth maps (B, 1, H, W)."""
    inv_depth = 1.0 / depth.flatten(1)
    return inv_depth.std(dim=1, correction=0) / inv_depth.mean(dim=1)


# Validation metrics: per network, the share of channels that are ever active (ReLU output
# above zero at some pixel of some validation sample) in its least active ReLU layer. Near 1 at
# initialisation; near 0 when a layer died, which the gradients alone may not show (a dead
# depth encoder still passes gradient through its skip connections).
LIVE_CHANNELS = {
    "depth_net": "val_depth_net_live_channels",
    "pose_net": "val_pose_net_live_channels",
}
# Below this share a layer has died. On 16 test frames of the learning benchmark, the depth
# net of a healthy 6000-step run had 0.32 in its least active layer (the deepest encoder
# stage, 1x1 at 128x128), that of the run whose depth encoder died 0.02 in several layers.
DEAD_LAYER_SHARE = 0.1


class LiveChannels:
    """Records, while active, which channels of every ReLU in ``networks`` fire at all.

    A context manager: forward hooks are attached on entry and removed on exit;
    ``least_live_share()`` is then the share of ever-active channels of the network's least
    active ReLU layer.
    """

    def __init__(self, networks: Mapping[str, torch.nn.Module]) -> None:
        self.networks = dict(networks)
        self.fired: dict[str, dict[str, torch.Tensor]] = {name: {} for name in self.networks}
        self._handles: list[Any] = []

    def __enter__(self) -> LiveChannels:
        for network, module in self.networks.items():
            for name, layer in module.named_modules():
                if isinstance(layer, torch.nn.ReLU):
                    self._handles.append(layer.register_forward_hook(self._hook(network, name)))
        return self

    def __exit__(self, *exc: object) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles.clear()

    def _hook(self, network: str, layer: str):
        def record(module: torch.nn.Module, inputs: Any, output: torch.Tensor) -> None:
            fired = (output.detach() > 0).flatten(2).any(dim=2).any(dim=0)  # (C,)
            seen = self.fired[network].get(layer)
            self.fired[network][layer] = fired if seen is None else seen | fired

        return record

    def least_live_share(self) -> dict[str, float]:
        """Per network with at least one ReLU that ran: min over layers of the live share."""
        return {
            network: min(float(fired.float().mean()) for fired in layers.values())
            for network, layers in self.fired.items()
            if layers
        }


@torch.no_grad()
def validate(
    model: SfMModel, batches: Iterable[Mapping[str, Any]], device: torch.device | str = "cpu"
) -> dict[str, float]:
    """Validation metrics of ``model`` over ``batches`` (``collate_with_truth`` batches).

    Returns:
        ``val_loss``, ``val_photometric``, ``val_samples``, ``val_inv_depth_cv`` (the
        predicted depth's spatial variation, ``inverse_depth_variation``: below
        ``FLAT_DEPTH_CV`` the depth net has collapsed to a flat map),
        ``val_depth_net_live_channels`` and ``val_pose_net_live_channels`` (``LiveChannels``:
        below ``DEAD_LAYER_SHARE`` a layer of that network has died),
        ``val_static_t_share`` and ``val_static_yaw_share`` (``metrics.static_pair_shares``:
        near 1 the pose net answers a frame paired with itself as it answers the true pair,
        that is, it does not look at the motion), ``val_stride2_step_ratio`` (``STRIDE2_RATIO``;
        with GT poses ``val_stride2_step_ratio_true`` beside it) and, for a two-stream net with
        a prediction per tower, ``val_rgb_tower_stride2_step_ratio``,
        ``val_rgb_tower_static_t_share`` and their ``depth`` twins (``_tower_metrics``: is
        each tower measuring the motion?); with GT depth in the
        shards also ``val_abs_rel`` and ``val_a1`` (delta < 1.25, median scaled, 1e-3..80 m,
        no Garg crop: that is a KITTI-LiDAR convention); with GT poses also ``val_ate5_mean``,
        ``val_ate5_std``, ``val_ate3_mean``, ``val_ate3_std`` (metres, SfMLearner protocol,
        pooled over chains) where chains are long enough, with the straight-ahead baseline
        beside them (``pose_metrics``).
    """
    next_context = _next_context(model)
    generator = torch.Generator(device=device).manual_seed(VALIDATION_SEED)
    was_training = model.training
    model.eval()
    totals = {"loss": 0.0, "photometric": 0.0, "inv_depth_cv": 0.0}
    count = 0
    sessions, indices, motions, poses, depth_gt, depth_pred = [], [], [], [], [], []
    moving, targets = [], []  # every sample's T_next_cur; its (I_t, scale-0 disparity)
    stride = _stride_contexts(model)  # (index of t-1, index of t+1) in the contexts, or None
    one_steps, skip_pairs, true_steps = [], [], []  # |t| of t-1 -> t; (I_t-1, I_t+1); truth
    live = LiveChannels({network: getattr(model, network) for network in LIVE_CHANNELS})
    try:
        with live:  # hooks on for the whole pass, removed even if it fails
            for batch in batches:
                out = model(
                    batch["rgb_tgt"].to(device),
                    batch["rgb_ctx"].to(device),
                    batch["K"].to(device),
                    generator=generator,
                )
                size = len(batch["rgb_tgt"])
                totals["loss"] += float(out.loss.total) * size
                totals["photometric"] += float(out.loss.photometric) * size
                totals["inv_depth_cv"] += float(inverse_depth_variation(out.depth).sum())
                count += size
                predicted_depth = out.depth[:, 0].cpu().numpy()
                motion = out.T_ctx_tgt[:, next_context].double().cpu().numpy()
                moving.append(motion)
                targets.append((batch["rgb_tgt"].to(device), out.disps[0].detach()))
                if stride is not None:
                    prev, nxt = stride
                    one_steps.append(out.T_ctx_tgt[:, prev, :3, 3].norm(dim=-1).double().cpu())
                    skip_pairs.append(
                        (
                            batch["rgb_ctx"][:, prev].to(device),
                            batch["rgb_tgt"].to(device),
                            out.disps[0].detach(),
                            batch["rgb_ctx"][:, nxt].to(device),
                        )
                    )
                for i in range(size):
                    if batch["depth_gt"][i] is not None:
                        gt = batch["depth_gt"][i]
                        depth_gt.append(gt)
                        depth_pred.append(resize_depth(predicted_depth[i], gt.shape))
                    if batch["poses"][i] is not None:
                        sessions.append(batch["session"][i])
                        indices.append(tuple(batch["frame_indices"][i]))
                        motions.append(motion[i])
                        poses.append(batch["poses"][i])
                        true_steps.append(stride_steps(batch["poses"][i]))
        # After the live-channel hooks: these pairs are not the pose net's training inputs.
        with torch.no_grad():
            static = [model.predict_static_pose(rgb, disp).double().cpu() for rgb, disp in targets]
            strides = [_stride_pair_predictions(model, *frames) for frames in skip_pairs]
    finally:
        model.train(was_training)
    if count == 0:
        raise ValueError("validation got no samples")
    metrics = {f"val_{name}": value / count for name, value in totals.items()}
    metrics["val_samples"] = float(count)
    metrics |= {LIVE_CHANNELS[net]: share for net, share in live.least_live_share().items()}
    shares = static_pair_shares(torch.cat(static).numpy(), np.concatenate(moving))
    metrics |= {f"val_{name}": value for name, value in shares.items()}
    if one_steps:
        two = torch.cat([steps.pop("fused") for steps in strides]).numpy()
        metrics[STRIDE2_RATIO] = mean_ratio(two, torch.cat(one_steps).numpy())
        metrics |= _tower_metrics(strides)
    if true_steps:
        one, two = np.array(true_steps).T  # (2, M)
        metrics[f"{STRIDE2_RATIO}_true"] = mean_ratio(two, one)
    if depth_gt:
        depth = eigen_depth_metrics(depth_gt, depth_pred, garg_crop=False).metrics
        metrics |= {"val_abs_rel": depth["abs_rel"], "val_a1": depth["a1"]}
    if motions:
        metrics |= pose_metrics(sessions, indices, np.stack(motions), poses)
    return metrics


# The validation 5-frame ATE over the straight-ahead baseline's on the same chains.
VS_STRAIGHT = "val_ate5_vs_straight"
# Above this static share (metrics.static_pair_shares) the pose net answers a frame paired
# with itself with most of the step it predicts for the true pair: it reads the motion off the
# first image (every pose net of the learning benchmark so far: 0.99-1.00), not off the pair.
STATIC_T_SHARE = "val_static_t_share"
IMAGE_READER_SHARE = 0.9
# The step the pose net predicts for (I_t-1, I_t+1) over the one for (I_t-1, I_t), over the
# validation samples: near the truth (~2, ``_true`` beside it with GT poses) for a net that
# measures the motion, 1 for one that reads the step off the first image.
STRIDE2_RATIO = "val_stride2_step_ratio"


def pose_metrics(
    sessions: Sequence[str],
    frame_indices: Sequence[tuple[int, int, int]],
    T_next_cur: np.ndarray,
    poses: Sequence[np.ndarray],
) -> dict[str, float]:
    """Snippet ATE of the chained predictions, and of the straight-ahead baseline beside it.

    ``val_ate<n>_mean`` / ``_std`` for the model; ``val_ate<n>_straight`` for a constant
    straight-ahead step on the same chains, and ``val_ate5_vs_straight``, their ratio: above 1
    the pose net is worse than that trivial prior (a diverged or degenerate run, e.g. one that
    explains forward motion as pitch), which the loss alone does not show. With two samples or
    more, ``val_yaw_corr`` and ``val_yaw_gain`` of the per-sample turns (a pose net can beat
    straight-ahead on snippet ATE while turning a tenth as much as the car). Arguments as
    ``chain_samples``; chains too short for a snippet length give no entry for it.
    """
    straight = np.repeat(STRAIGHT_AHEAD_STEP[None], len(T_next_cur), axis=0)
    chains = chain_samples(sessions, frame_indices, T_next_cur, poses)
    baseline = chain_samples(sessions, frame_indices, straight, poses)
    metrics = {}
    for num_frames in SNIPPET_LENGTHS:
        errors = pooled_snippet_ate(chains, num_frames)
        if len(errors):
            metrics[f"val_ate{num_frames}_mean"] = float(errors.mean())
            metrics[f"val_ate{num_frames}_std"] = float(errors.std())
            metrics[f"val_ate{num_frames}_straight"] = float(
                pooled_snippet_ate(baseline, num_frames).mean()
            )
    if metrics.get("val_ate5_straight", 0.0) > 0.0:
        metrics[VS_STRAIGHT] = metrics["val_ate5_mean"] / metrics["val_ate5_straight"]
    if len(T_next_cur) >= 2:  # does the pose net turn, and by how much (metrics.turn_agreement)
        gt_next_cur = np.stack([relative_transforms(p[1:])[0] for p in poses])  # t -> t+1
        turns = turn_agreement(gt_next_cur, T_next_cur)
        metrics |= {f"val_{name}": value for name, value in turns.items()}
    return metrics


def stride_steps(poses: np.ndarray) -> tuple[float, float]:
    """The true step lengths t-1 -> t and t-1 -> t+1 of one sample's (3, 4, 4) ``T_world_cam``."""
    centres = poses[:, :3, 3]
    return (
        float(np.linalg.norm(centres[1] - centres[0])),
        float(np.linalg.norm(centres[2] - centres[0])),
    )


def _stride_pair_predictions(
    model: SfMModel,
    prev: torch.Tensor,
    tgt: torch.Tensor,
    tgt_disp: torch.Tensor,
    nxt: torch.Tensor,
) -> dict[str, Any]:
    """For frames (B, 3, H, W) t-1, t (with its scale-0 disparity) and t+1: ``"fused"``, the
    (B,) predicted step length t-1 -> t+1; and where the pose net has a prediction per tower
    (``SfMModel.tower_pose_vecs``), each tower's (B, 6) pose vectors of the pairs
    (t-1, t), (t-1, t+1), (t, t) and (t, t+1), under its name."""
    disp_prev, disp_next = model.pose_disparity(prev), model.pose_disparity(nxt)
    if not model.has_tower_predictions:
        T = model.predict_pose(prev, nxt, disp_prev, disp_next)
        return {"fused": T[:, :3, 3].norm(dim=-1).double().cpu()}
    predictions: dict[str, Any] = {}
    pairs = {
        "one": (prev, tgt, disp_prev, tgt_disp),
        "two": (prev, nxt, disp_prev, disp_next),
        "static": (tgt, tgt, tgt_disp, tgt_disp),
        "moving": (tgt, nxt, tgt_disp, disp_next),
    }
    for pair, frames in pairs.items():
        towers = model.tower_pose_vecs(*frames)
        if pair == "two":  # the fused answer from the same pass (``PoseNet.fuse``)
            fused = model.pose_net.fuse(towers)[:, :3].norm(dim=-1)
            predictions["fused"] = fused.double().cpu()
        for tower, vec in towers.items():
            predictions.setdefault(tower, {})[pair] = vec.double().cpu()
    return predictions


def _tower_metrics(strides: list[dict[str, Any]]) -> dict[str, float]:
    """``val_<tower>_tower_stride2_step_ratio`` and ``val_<tower>_tower_static_t_share`` of
    each pose tower's own answer (``_stride_pair_predictions``): a two-stream net can measure
    the motion with one tower while the other answers a constant (stride-2 ratio 1)."""
    metrics = {}
    for tower in strides[0] if strides else ():
        vectors = {
            pair: torch.cat([steps[tower][pair] for steps in strides])
            for pair in ("one", "two", "static", "moving")
        }
        one, two = (vectors[pair][:, :3].norm(dim=-1).numpy() for pair in ("one", "two"))
        metrics[f"val_{tower}_tower_stride2_step_ratio"] = mean_ratio(two, one)
        static, moving = (
            pose_vec_to_transform(vectors[pair]).numpy() for pair in ("static", "moving")
        )
        shares = static_pair_shares(static, moving)
        metrics[f"val_{tower}_tower_static_t_share"] = shares["static_t_share"]
    return metrics


def _stride_contexts(model: SfMModel) -> tuple[int, int] | None:
    """Indices of the t-1 and t+1 contexts, None when the model has not both."""
    offsets = tuple(model.context_offsets)
    if -1 not in offsets or 1 not in offsets:
        return None
    return offsets.index(-1), offsets.index(1)


def _next_context(model: SfMModel) -> int:
    """Index of the t+1 context in the model's ``context_offsets``."""
    offsets = tuple(model.context_offsets)
    if NEXT_OFFSET not in offsets:
        raise ValueError(f"validation chains t -> t+1 motion; context offsets are {offsets}")
    return offsets.index(NEXT_OFFSET)


def _to_uint8(image: torch.Tensor) -> np.ndarray:
    """(3, H, W) in [0, 1] -> (H, W, 3) uint8."""
    return (image.clamp(0, 1) * 255).round().byte().permute(1, 2, 0).cpu().numpy()


def colorize(values: np.ndarray) -> np.ndarray:
    """(H, W) values -> (H, W, 3) uint8 RGB, normalised to the 5th..95th percentile."""
    low, high = np.percentile(values, [5, 95])
    scaled = np.clip((values - low) / max(high - low, 1e-12), 0, 1)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), PANEL_COLORMAP)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@torch.no_grad()
def sample_panel(model: SfMModel, batch: Mapping[str, torch.Tensor]) -> np.ndarray:
    """Target | inverse depth | next frame warped into the target | auto-mask, of sample 0.

    The auto-mask is white where a warped source beat every unwarped one (the pixels that
    train the networks, paper eq. 2). Eval mode: what the model predicts, not augmented.

    Returns:
        (H, 4W, 3) uint8 RGB.
    """
    next_context = _next_context(model)
    generator = torch.Generator(device=batch["rgb_tgt"].device).manual_seed(VALIDATION_SEED)
    was_training = model.training
    model.eval()
    try:
        tgt, ctx, K = (batch[name][:1] for name in ("rgb_tgt", "rgb_ctx", "K"))
        out = model(tgt, ctx, K, generator=generator)
        ssim_weight = model.objective_spec.ssim_weight
        warped_errors = per_source_photometric_errors(out.warped, tgt, ssim_weight=ssim_weight)
        identity_errors = per_source_photometric_errors(ctx, tgt, ssim_weight=ssim_weight)
        automask = min_reprojection(warped_errors, identity_errors, generator=generator).automask[
            0, 0
        ]
    finally:
        model.train(was_training)
    inv_depth = (1.0 / out.depth[0, 0]).cpu().numpy()
    mask = (automask.cpu().numpy().astype(np.uint8) * 255)[..., None].repeat(3, axis=2)
    tiles = [_to_uint8(tgt[0]), colorize(inv_depth), _to_uint8(out.warped[0, next_context]), mask]
    return np.concatenate(tiles, axis=1)
