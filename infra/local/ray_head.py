"""A real Ray head on this machine, bound to 127.0.0.1: start, stop, status.

    python infra/local/ray_head.py start [--cpus 2] [--port 6379] [--dashboard-port 8265]
                                         [--agent-port 52365]
    python infra/local/ray_head.py status
    python infra/local/ray_head.py stop [--keep-temp]

``start`` runs ``ray start --head --block`` in the background (its sessions, sockets and logs
under ``/tmp/twostream-ray-<uid>-<port>``) with
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (otherwise Ray binds to the machine's network address;
docs/ecosystem.md #20). Ray 2.61 keeps token authentication on, and ``ray start --head`` refuses
to start without a token, so ``start`` first runs ``ray get-auth-token --generate``: it creates
``~/.ray/auth_token`` on a machine that has never run Ray and keeps an existing one (or the one
``$RAY_AUTH_TOKEN`` / ``$RAY_AUTH_TOKEN_PATH`` give). Every client on this machine (``ray job
submit``, the training jobs' ``ray.init``, the health checks here) reads the same token the same
way (docs/ecosystem.md #19). ``start`` then waits until the dashboard's Jobs API answers and so
does the head node's dashboard agent, which runs submitted jobs (the dashboard answers seconds
before it, and a submission in between fails with "No available agent"; a port another Ray's
agent holds keeps it from starting at all), and records the PID and addresses in
``<state dir>/ray-head.json``. It is idempotent: a healthy head it started before is reused.
``stop`` sends SIGTERM to that one process only, which drains and stops the processes it
started (never ``ray stop``, which would kill every Ray of the user), waits for it, and then
removes the head's temp folder (``--keep-temp`` keeps its logs).

Then: ``RAY_ADDRESS=<gcs address>`` for ``ray.init`` (the training jobs), and
``ray job submit --address <dashboard url>`` for jobs. ``status`` prints both.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import service

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_STATE_DIR = REPO_ROOT / "data" / "local" / "ray"
NAME = "ray-head"
HOST = "127.0.0.1"
TOKEN_FILE = Path("~/.ray/auth_token")  # Ray's default place, shown in messages as Ray names it
MARKER = ("start", "--head", "--block")
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
HTTP_OK = 200
HTTP_NO_TOKEN, HTTP_BAD_TOKEN = 401, 403  # what the dashboard answers


class TokenError(RuntimeError):
    """The head and this machine's clients do not share an auth token."""


def temp_dir(port: int) -> Path:
    # Ray's Unix sockets live under its temp dir and must stay under ~100 characters. One per
    # GCS port: two heads sharing a temp dir share its runtime-env package cache, and a job
    # on one then fails to fetch its working dir ("Failed to download runtime_env file").
    return Path(f"/tmp/twostream-ray-{os.getuid()}-{port}")


def token_location() -> str:
    """Where Ray takes this machine's token from, in its order of precedence."""
    if os.environ.get("RAY_AUTH_TOKEN"):
        return "$RAY_AUTH_TOKEN"
    if os.environ.get("RAY_AUTH_TOKEN_PATH"):
        return os.environ["RAY_AUTH_TOKEN_PATH"]
    return str(TOKEN_FILE)


def auth_disabled() -> bool:
    return os.environ.get("RAY_AUTH_MODE", "").lower() == "disabled"


def auth_token(generate: bool) -> str | None:
    """This machine's Ray auth token, created first when ``generate`` and none exists.

    Asks Ray's own CLI (``ray get-auth-token [--generate]``), so the token is the one every
    Ray client here will send. None when token auth is off (``RAY_AUTH_MODE=disabled``), or
    when there is no token and ``generate`` is False.
    """
    if auth_disabled():
        return None
    command = [service.executable("ray"), "get-auth-token", *(["--generate"] if generate else [])]
    result = subprocess.run(command, capture_output=True, text=True, check=False, timeout=120)
    token = result.stdout.strip().splitlines()[-1] if result.stdout.strip() else ""
    if result.returncode == 0 and token:
        return token
    if not generate:
        return None
    raise TokenError(
        f"could not create or read the Ray auth token at {token_location()}: "
        f"{(result.stderr or result.stdout).strip()[-500:]} (fix: make ~/.ray writable, or set "
        "RAY_AUTH_TOKEN_PATH to a readable file holding a token)"
    )


def auth_headers(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def healthy(state: dict, token: str | None) -> bool:
    """The Jobs API and the job agent answer, with the auth token.

    Raises:
        TokenError: the head refuses the token (HTTP 401 or 403), so it runs with another
            token than this machine's.
    """
    headers = auth_headers(token)
    urls = [f"{state['dashboard_url']}/api/version"]
    if "agent_url" in state:
        urls.append(f"{state['agent_url']}/api/healthz")
    for url in urls:
        status = service.http_status(url, headers)
        if status in (HTTP_NO_TOKEN, HTTP_BAD_TOKEN):
            problem = "no token" if token is None else f"the token in {token_location()}"
            raise TokenError(
                f"the Ray head at {state['dashboard_url']} refuses {problem} (HTTP {status}): "
                "it was started with another token. Fix: `python infra/local/ray_head.py stop`, "
                "then `start` again, or set RAY_AUTH_TOKEN_PATH to the file of the token the "
                "head was started with"
            )
        if status != HTTP_OK:
            return False
    return True


def start(state_dir: Path, cpus: int, port: int, dashboard_port: int, agent_port: int) -> dict:
    token = auth_token(generate=True)  # `ray start --head` panics without one
    command = [
        service.executable("ray"),
        "start",
        "--head",
        "--block",
        "--num-cpus",
        str(cpus),
        "--node-ip-address",
        HOST,
        "--port",
        str(port),
        "--dashboard-host",
        HOST,
        "--dashboard-port",
        str(dashboard_port),
        "--dashboard-agent-listen-port",
        str(agent_port),
        "--disable-usage-stats",
        "--temp-dir",
        str(temp_dir(port)),
    ]
    state = service.start(
        state_dir,
        NAME,
        command,
        marker=MARKER,
        healthy=lambda state: healthy(state, token),
        info={
            "gcs_address": f"{HOST}:{port}",
            "dashboard_url": f"http://{HOST}:{dashboard_port}",
            "agent_url": f"http://{HOST}:{agent_port}",
            "temp_dir": str(temp_dir(port)),
        },
        env=LOOPBACK_ENV,
    )
    print(
        f"ray head up (pid {state['pid']}): RAY_ADDRESS={state['gcs_address']}, "
        f"jobs at {state['dashboard_url']}"
    )
    return state


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("action", choices=("start", "stop", "status"))
    p.add_argument("--cpus", type=int, default=os.cpu_count())
    p.add_argument("--port", type=int, default=6379)
    p.add_argument("--dashboard-port", type=int, default=8265)
    p.add_argument("--agent-port", type=int, default=52365, help="the dashboard agent's HTTP")
    p.add_argument("--state-dir", type=Path, default=DEFAULT_STATE_DIR)
    p.add_argument("--keep-temp", action="store_true", help="stop: keep the head's temp folder")
    args = p.parse_args(argv)
    if args.action == "start":
        try:
            start(args.state_dir, args.cpus, args.port, args.dashboard_port, args.agent_port)
        except RuntimeError as error:  # TokenError included
            print(f"ray_head: {error}", file=sys.stderr)
            return 1
    elif args.action == "stop":
        state = service.read_state(args.state_dir, NAME)
        # The process alone: ray start --block drains and stops what it started.
        stopped = service.stop(args.state_dir, NAME, marker=MARKER)
        if stopped and state and state.get("temp_dir") and not args.keep_temp:
            # Only once the head is gone: its processes write there until they exit.
            shutil.rmtree(state["temp_dir"], ignore_errors=True)
        print("ray head stopped" if stopped else "no ray head started from here")
    else:
        token = auth_token(generate=False)
        try:
            return service.print_status(args.state_dir, NAME, lambda s: healthy(s, token))
        except TokenError as error:
            print(f"ray_head: {error}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
