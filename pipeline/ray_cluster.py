"""Joining a Ray cluster, or starting an embedded one, with errors a user can act on.

Ray 2.61 keeps token authentication on (docs/ecosystem.md #19): a client sends the token it
finds in ``$RAY_AUTH_TOKEN``, the file ``$RAY_AUTH_TOKEN_PATH`` names, or ``~/.ray/auth_token``.
A cluster started with another token refuses the connection with a long traceback; ``connect``
turns that into one line that names where the token came from and how to fix it.
"""

from __future__ import annotations

import os

import ray


class RayConnectionError(ValueError):
    """This process cannot join the cluster ``$RAY_ADDRESS`` names (a user error)."""


def token_location() -> str:
    """Where Ray takes this machine's token from, in Ray's order of precedence."""
    if os.environ.get("RAY_AUTH_TOKEN"):
        return "$RAY_AUTH_TOKEN"
    return os.environ.get("RAY_AUTH_TOKEN_PATH") or "~/.ray/auth_token"


def connect(*, num_cpus: int | None = None, log_to_driver: bool = True) -> bool:
    """Join ``$RAY_ADDRESS``, or start an embedded local Ray on ``num_cpus`` CPUs.

    Returns True when this call started Ray (the caller shuts it down), False when it joined
    a cluster or Ray was already initialised.

    Raises:
        RayConnectionError: the cluster refuses this machine's auth token.
    """
    if ray.is_initialized():
        return False
    address = os.environ.get("RAY_ADDRESS")
    if not address:
        # Loopback only when the job script set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 before
        # importing ray (jobs/*.py do; docs/ecosystem.md #20).
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=log_to_driver)
        return True
    try:
        ray.init(log_to_driver=log_to_driver)
    except ray.exceptions.AuthenticationError:
        raise RayConnectionError(
            f"the Ray cluster at RAY_ADDRESS={address} refuses the auth token from "
            f"{token_location()}. Fix: copy the token the cluster was started with (`ray "
            "get-auth-token` on its head node) to ~/.ray/auth_token here, or point "
            "RAY_AUTH_TOKEN_PATH at it; a cluster started with RAY_AUTH_MODE=disabled needs "
            "RAY_AUTH_MODE=disabled here too"
        ) from None
    return False
