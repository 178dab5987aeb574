"""Label-free terms on the pose net's answers for frame pairs the objective does not see: a
frame with itself, a frame with its view from a turned camera, a sample's two contexts
(docs/method.md a.7). None is the paper's; each is off unless its ``loss.*_weight`` is set
(``models.options.Pressures``). Every function is pure and returns a scalar tensor.
"""

from __future__ import annotations

import torch

from models.losses import photometric_error


def static_pair_share(static_vec: torch.Tensor, moving_vec: torch.Tensor) -> torch.Tensor:
    """How much motion a pose net predicts for frames paired with themselves, scale-free.

    The true motion of a frame paired with itself is the identity whatever the frame shows,
    so this needs no label: the batch's mean translation (and rotation) length of the static
    pairs over that of the true pairs, the latter detached, so the term cannot be lowered by
    shrinking every motion (and with it the monocular scale) instead of comparing the frames.

    Args:
        static_vec: (B, 6) pose vectors ``[tx, ty, tz, rx, ry, rz]`` of the pairs (I, I).
        moving_vec: (M, 6) pose vectors of true pairs of the same batch.

    Returns:
        Scalar: translation share plus rotation share (0 for a net that answers the identity;
        about 2 for one that answers a static pair like a moving one).
    """
    moving = moving_vec.detach()
    shares = [
        static_vec[:, dof].norm(dim=-1).mean() / (moving[:, dof].norm(dim=-1).mean() + 1e-6)
        for dof in (slice(0, 3), slice(3, 6))
    ]
    return shares[0] + shares[1]


def rotation_pair_error(predicted_vec: torch.Tensor, true_vec: torch.Tensor) -> torch.Tensor:
    """Mean absolute error (radians) of the rotation part of (B, 6) pose vectors
    ``[tx, ty, tz, rx, ry, rz]``: the turn of a ``models.sample_transforms.rotation_pairs`` pair is
    known by construction; its translation (none) is left alone, so the term cannot pull the
    step length, and with it the depth scale, anywhere."""
    return (predicted_vec[:, 3:] - true_vec[:, 3:]).abs().mean()


def composition_error(
    predicted_vec: torch.Tensor, composed_vec: torch.Tensor, *, include_rotation: bool = True
) -> torch.Tensor:
    """How far the pose net's motion between two frames is from the composition of its
    motions through a frame between them, scale-free.

    Motions compose: ``T_c1_c0 = T_c1_t T_t_c0`` for any frames, so this needs no label. A net
    that reads the step off its first image answers the pair (c0, c1), twice as far apart as
    (c0, t), with the step of (c0, t), and it cannot meet the composition without reading
    the second frame. The composition is detached: the term pulls the long pair's answer
    towards the short pairs' and can never lower itself by shrinking the short ones, which
    the photometric loss alone trains (a motion norm that could shrink collapsed the static-
    pair term, docs/research-notes.md).

    Args:
        predicted_vec: (B, 6) pose vectors ``[tx, ty, tz, rx, ry, rz]`` of ``T_c1_c0``.
        composed_vec: (B, 6) pose vectors of the composed ``T_c1_t T_t_c0`` (detached here).
        include_rotation: add the rotation's part. On turns of a tenth of a degree per frame
            its denominator is tiny, so its gradient is large and noisy next to the
            translation's (docs/research-notes.md); False scores the translation alone.

    Returns:
        Scalar: the mean absolute translation error over the batch's mean composed
        translation length, plus the same for the rotation when ``include_rotation``.
    """
    composed = composed_vec.detach()
    translation, rotation = (
        (predicted_vec[:, dof] - composed[:, dof]).abs().sum(dim=-1).mean()
        / (composed[:, dof].norm(dim=-1).mean() + 1e-6)
        for dof in (slice(0, 3), slice(3, 6))
    )
    return translation + rotation if include_rotation else translation


def static_view_error(
    warped: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, *, ssim_weight: float
) -> torch.Tensor:
    """Photometric error of a target warped onto itself with the motion the pose net
    predicted for the target paired with itself.

    The truth of that pair is the identity, which warps the target onto itself exactly at
    any depth, so the term needs no label and is zero there. It is the objective's own
    error on a static pair without the auto-mask (which would mask every pixel of it).
    Warping with the predicted depth keeps it free of the monocular scale: a step and a depth
    shrunk together move the pixels as before, so a net cannot lower it by shrinking every
    motion; only an answer nearer the identity for this pair than for a moving one lowers it.

    Args:
        warped: (B, 3, H, W) the target warped with its own depth and the static pair's motion.
        target: (B, 3, H, W) in [0, 1].
        valid: (B, 1, H, W) bool, where the warp lands inside the image (``warp_image``).
        ssim_weight: alpha of ``photometric_error``.

    Returns:
        Scalar: the mean error over the valid pixels.
    """
    error = photometric_error(warped, target, ssim_weight=ssim_weight)  # (B, 1, H, W)
    if valid.shape != error.shape:  # a (B, H, W) mask would broadcast to (B, B, H, W)
        raise ValueError(f"valid must be {tuple(error.shape)}, got {tuple(valid.shape)}")
    weight = valid.to(error.dtype)
    return (error * weight).sum() / weight.sum().clamp(min=1.0)
