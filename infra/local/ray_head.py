"""A real Ray head on this machine, bound to 127.0.0.1: start, stop, status.

    python infra/local/ray_head.py start [--cpus 2] [--port 6379] [--dashboard-port 8265]
                                         [--agent-port 52365]
    python infra/local/ray_head.py status
    python infra/local/ray_head.py stop [--keep-temp]

``start`` runs ``ray start --head --block`` in the background (its sessions, sockets and logs
under ``/tmp/twostream-ray-<uid>-<port>``) with
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (otherwise Ray binds to the machine's network address;
ECOSYSTEM #20), waits until the dashboard's Jobs API answers (with the auth token Ray 2.61
creates in ``~/.ray/auth_token``; ECOSYSTEM #19) and so does the head node's dashboard agent,
which runs submitted jobs (the dashboard answers seconds before it, and a submission in
between fails with "No available agent"; a port another Ray's agent holds keeps it from
starting at all), and records the PID and addresses in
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
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import service

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_STATE_DIR = REPO_ROOT / "data" / "local" / "ray"
NAME = "ray-head"
HOST = "127.0.0.1"
TOKEN_FILE = Path.home() / ".ray" / "auth_token"
MARKER = ("start", "--head", "--block")
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}


def temp_dir(port: int) -> Path:
    # Ray's Unix sockets live under its temp dir and must stay under ~100 characters. One per
    # GCS port: two heads sharing a temp dir share its runtime-env package cache, and a job
    # on one then fails to fetch its working dir ("Failed to download runtime_env file").
    return Path(f"/tmp/twostream-ray-{os.getuid()}-{port}")


def healthy(state: dict) -> bool:
    """The Jobs API and the job agent answer (with the auth token when Ray created one)."""
    headers = {}
    if TOKEN_FILE.is_file():
        headers["Authorization"] = f"Bearer {TOKEN_FILE.read_text().strip()}"
    return service.http_ok(f"{state['dashboard_url']}/api/version", headers) and (
        "agent_url" not in state or service.http_ok(f"{state['agent_url']}/api/healthz", headers)
    )


def start(state_dir: Path, cpus: int, port: int, dashboard_port: int, agent_port: int) -> dict:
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
        healthy=healthy,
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
        except RuntimeError as error:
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
        return service.print_status(args.state_dir, NAME, healthy)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
