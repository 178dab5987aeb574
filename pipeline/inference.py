"""Run a trained model over a sequence: load it, predict pairwise motion and depth, batched.

Used by ``jobs/evaluate.py --run`` and ``jobs/infer.py``. A model comes from a checkpoint
folder (or its ``checkpoint.pt``) or from an mlflow run id, whose ``checkpoint/last``
artifact is downloaded; the network is rebuilt from the config stored in the checkpoint, so
nothing else has to match.

``predict_sequence`` streams frames at the network's input size in chunks of ``batch_size``:
the depth net runs once per frame (a frame's disparity serves both pairs it belongs to) and the
pose net once per consecutive pair (t, t+1), giving ``T_{t+1}_t`` in the project's convention
(``models/geometry.py``), ready for ``pipeline.trajectory.chain_relative_transforms``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from models.sfm import SfMModel
from pipeline.build import build_sfm_model
from pipeline.checkpoint import checkpoint_config, load_checkpoint, load_weights
from pipeline.config import TrainConfig

# A training run's artifacts (pipeline.training_job logs them at the end).
CHECKPOINT_ARTIFACTS = "checkpoint"
LAST, BEST = "last", "best"
DEFAULT_BATCH = 16


@dataclass(frozen=True)
class CheckpointSource:
    path: str  # local checkpoint folder, or the checkpoint file given
    run: dict[str, str] | None  # the mlflow run it came from (``tracking.describe_run``)


def resolve_checkpoint(source: str, *, uri: str | None, download_to: Path) -> CheckpointSource:
    """A checkpoint folder or file as given, or an mlflow run id's ``checkpoint/last``.

    Raises:
        ValueError: neither an existing checkpoint nor a run of the store (with its reason).
    """
    path = Path(source)
    if path.exists():
        # Kept as given (a file named e.g. best.pt stays that file, not its folder's default).
        load_checkpoint(path)  # fails early, naming the file, if it is not a checkpoint
        return CheckpointSource(str(path.resolve()), None)
    if uri is None:
        raise ValueError(f"{source}: no such checkpoint, and mlflow is off")
    from pipeline import tracking  # mlflow is slow to import; a local checkpoint needs none

    run = tracking.describe_run(uri, source)
    local = tracking.download_run_artifacts(
        uri, source, f"{CHECKPOINT_ARTIFACTS}/{LAST}", download_to
    )
    return CheckpointSource(str(local), run)


def load_model(location: str | Path, *, averaged: bool = True) -> tuple[SfMModel, TrainConfig]:
    """The trained model of a checkpoint folder or file, in eval mode, with its config.

    ``averaged``: the weight average's weights when the checkpoint has one (False: the
    trained weights; ``pipeline.checkpoint.load_weights``).
    """
    checkpoint = load_checkpoint(location)
    cfg = checkpoint_config(checkpoint)
    model = build_sfm_model(cfg)
    load_weights(model, checkpoint, averaged=averaged)
    return model.eval(), cfg


@dataclass(frozen=True)
class SequencePrediction:
    T_next_prev: np.ndarray  # (N-1, 4, 4) float64 T_{t+1}_t for every consecutive pair
    num_frames: int
    seconds: float  # wall time of the network passes (decoding included)
    # (N-1, 4, 4) the motion predicted for each pair's first frame paired with itself (the
    # truth: identity), when asked for (``static_pairs``); see metrics.static_pair_shares
    T_static: np.ndarray | None = None
    # (N-2, 4, 4) T_{t+2}_t predicted from the pair (I_t, I_t+2), when asked for
    # (``stride_pairs``); see metrics.stride2_step_ratios
    T_skip: np.ndarray | None = None

    @property
    def frames_per_s(self) -> float:
        return self.num_frames / self.seconds if self.seconds > 0 else float("nan")


def _chunks(frames: Iterable[np.ndarray], size: int) -> Iterator[torch.Tensor]:
    chunk: list[np.ndarray] = []
    for frame in frames:
        chunk.append(frame)
        if len(chunk) == size:
            yield torch.from_numpy(np.stack(chunk)).permute(0, 3, 1, 2)
            chunk = []
    if chunk:
        yield torch.from_numpy(np.stack(chunk)).permute(0, 3, 1, 2)


@torch.no_grad()
def predict_sequence(
    model: SfMModel,
    frames: Iterable[np.ndarray],
    *,
    batch_size: int = DEFAULT_BATCH,
    on_depth: Callable[[int, np.ndarray], None] | None = None,
    on_progress: Callable[[int], None] | None = None,
    mirror_average: bool = False,
    static_pairs: bool = False,
    stride_pairs: bool = False,
) -> SequencePrediction:
    """Pairwise motion of consecutive frames (and optionally every frame's depth).

    Args:
        model: a trained ``SfMModel`` (put in eval mode here).
        frames: (H, W, 3) float32 RGB in [0, 1] at the model's input size, in time order.
        batch_size: frames per network pass.
        on_depth: called with (frame index, (H, W) depth in network units) for every frame.
        on_progress: called with the number of frames done after every chunk.
        mirror_average: average each motion with the mirrored pair's (``SfMModel.predict_pose``).
        static_pairs: also predict the motion of each pair's first frame paired with itself
            (``SequencePrediction.T_static``; a second pose pass).
        stride_pairs: also predict the motion of every pair of frames two apart,
            ``(I_t, I_t+2)`` (``SequencePrediction.T_skip``; another pose pass).

    Raises:
        ValueError: fewer than 2 frames.
    """
    model.eval()
    needs_disp = model.pose_net.two_stream or on_depth is not None
    two_stream = model.pose_net.two_stream
    motions: list[torch.Tensor] = []
    statics: list[torch.Tensor] = []
    skips: list[torch.Tensor] = []
    # The last two frames (and disparities) of the previous chunks: pairs reach back over
    # chunk boundaries, by one frame for consecutive pairs, by two for the stride-2 ones.
    tail_images: torch.Tensor | None = None
    tail_disp: torch.Tensor | None = None
    done = 0
    start = time.perf_counter()
    for images in _chunks(frames, batch_size):
        disp = model.depth_net(images)[0] if needs_disp else None  # (B, 1, H, W)
        if on_depth is not None:
            depth = model.depth_from_disp(disp)[:, 0].numpy()
            for offset, frame_depth in enumerate(depth):
                on_depth(done + offset, frame_depth)
        known = images if tail_images is None else torch.cat([tail_images, images])
        known_disp = disp if tail_disp is None or disp is None else torch.cat([tail_disp, disp])
        new = len(known) - len(images)  # index in ``known`` of this chunk's first frame
        pose_disp = known_disp if two_stream else None
        firsts, seconds, disp_firsts, disp_seconds = _pairs_into(known, pose_disp, new, 1)
        if len(firsts):
            motions.append(
                model.predict_pose(
                    firsts, seconds, disp_firsts, disp_seconds, mirror_average=mirror_average
                )
            )
            if static_pairs:
                statics.append(
                    model.predict_static_pose(firsts, disp_firsts, mirror_average=mirror_average)
                )
        if stride_pairs:
            skip_pairs = _pairs_into(known, pose_disp, new, 2)
            if len(skip_pairs[0]):
                skips.append(model.predict_pose(*skip_pairs, mirror_average=mirror_average))
        tail_images = known[-2:]
        tail_disp = None if known_disp is None else known_disp[-2:]
        done += len(images)
        if on_progress is not None:
            on_progress(done)
    if done < 2:
        raise ValueError(f"a trajectory needs at least 2 frames, got {done}")
    return SequencePrediction(
        torch.cat(motions).double().numpy(),
        done,
        time.perf_counter() - start,
        torch.cat(statics).double().numpy() if static_pairs else None,
        _stacked(skips) if stride_pairs else None,
    )


def _pairs_into(
    frames: torch.Tensor, disp: torch.Tensor | None, new: int, stride: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """(firsts, seconds, their disparities) of every pair ``stride`` frames apart among
    ``frames`` (K, 3, H, W) whose second frame is one of the new ones (index ``new`` on);
    disparities None when ``disp`` (K, 1, H, W) is None."""
    begin = max(new, stride)
    end = len(frames) - stride
    if disp is None:
        return frames[begin - stride : end], frames[begin:], None, None
    return frames[begin - stride : end], frames[begin:], disp[begin - stride : end], disp[begin:]


def _stacked(transforms: list[torch.Tensor]) -> np.ndarray:
    """(M, 4, 4) float64 of the (B_i, 4, 4) ``transforms``; (0, 4, 4) when there is none."""
    if not transforms:
        return np.zeros((0, 4, 4))
    return torch.cat(transforms).double().numpy()
