"""Where each training metric shows in the mlflow UI: grouped by the prefix before the slash.

The mlflow UI gives every prefix its own section of charts, so a training run logs
``train/...`` (the loss terms, the epoch), ``grad/...`` (gradient norms, global, per network
and at each input stream's first layer), ``lr/...`` (the learning rate of each network),
``perf/...`` (samples/s, step, data-wait and epoch times) and ``val/...`` (validation) instead
of one flat section. The training code computes the flat names (``loss``, ``grad_norm``,
``lr_pose_net``, ``samples_per_s``, ``val_ate5_mean``); ``logged_name`` maps them at the one
place they are logged, and readers of a run's history use it too.
"""

from __future__ import annotations

from collections.abc import Mapping

PERF = frozenset({"step_time_s", "data_wait_s", "samples_per_s", "epoch_time_s"})
GRAD_PREFIX, LR_PREFIX, VAL_PREFIX = "grad_norm", "lr_", "val_"


def logged_name(key: str) -> str:
    """The mlflow name of a training metric: ``val_ate5_mean`` -> ``val/ate5_mean``,
    ``grad_norm_pose_net`` -> ``grad/pose_net``, ``grad_norm`` -> ``grad/norm``,
    ``lr_depth_net`` -> ``lr/depth_net``, ``samples_per_s`` -> ``perf/samples_per_s``, any
    other (the loss terms, ``epoch``) -> ``train/<key>``."""
    if key.startswith(VAL_PREFIX):
        return "val/" + key.removeprefix(VAL_PREFIX)
    if key.startswith(GRAD_PREFIX):
        return "grad/" + (key.removeprefix(GRAD_PREFIX).lstrip("_") or "norm")
    if key.startswith(LR_PREFIX):
        return "lr/" + key.removeprefix(LR_PREFIX)
    if key in PERF:
        return "perf/" + key
    return "train/" + key


def logged_metrics(metrics: Mapping[str, float]) -> dict[str, float]:
    """``metrics`` under their ``logged_name``."""
    return {logged_name(key): value for key, value in metrics.items()}
