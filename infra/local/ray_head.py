"""A real Ray head on this machine, bound to 127.0.0.1: start, stop, status.

    python infra/local/ray_head.py start [--cpus 2] [--port 6379] [--dashboard-port 8265]
    python infra/local/ray_head.py status
    python infra/local/ray_head.py stop

``start`` runs ``ray start --head --block`` in the background with
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (otherwise Ray binds to the machine's network address;
ECOSYSTEM #20), waits until the dashboard's Jobs API answers (with the auth token Ray 2.61
creates in ``~/.ray/auth_token``; ECOSYSTEM #19), and records the PID and addresses in
``<state dir>/ray-head.json``. It is idempotent: a healthy head it started before is reused.
``stop`` sends SIGTERM to that one process only, which drains and stops the processes it
started (never ``ray stop``, which would kill every Ray of the user), and waits for it.

Then: ``RAY_ADDRESS=<gcs address>`` for ``ray.init`` (the training jobs), and
``ray job submit --address <dashboard url>`` for jobs. ``status`` prints both.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_STATE_DIR = REPO_ROOT / "data" / "local" / "ray"
STATE_FILE = "ray-head.json"
LOG_FILE = "ray-head.log"
HOST = "127.0.0.1"
TOKEN_FILE = Path.home() / ".ray" / "auth_token"
START_TIMEOUT_S = 90.0
STOP_TIMEOUT_S = 60.0
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}


def temp_dir() -> Path:
    # Ray's Unix sockets live under its temp dir and must stay under ~100 characters.
    return Path(f"/tmp/twostream-ray-{os.getuid()}")


def ray_executable() -> str:
    beside = Path(sys.executable).with_name("ray")
    return str(beside) if beside.exists() else "ray"


def read_state(state_dir: Path) -> dict | None:
    path = state_dir / STATE_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def is_our_process(pid: int) -> bool:
    """The PID still belongs to a ``ray start --head --block`` (not a reused PID)."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return b"start" in cmdline and b"--head" in cmdline and b"--block" in cmdline


def healthy(dashboard_url: str) -> bool:
    """The Jobs API answers (with the auth token when Ray created one)."""
    request = urllib.request.Request(f"{dashboard_url}/api/version")
    if TOKEN_FILE.is_file():
        request.add_header("Authorization", f"Bearer {TOKEN_FILE.read_text().strip()}")
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status == 200
    except (urllib.error.URLError, OSError):
        return False


def start(state_dir: Path, cpus: int, port: int, dashboard_port: int) -> dict:
    state = read_state(state_dir)
    if state and alive(state["pid"]) and is_our_process(state["pid"]):
        if healthy(state["dashboard_url"]):
            print(f"ray head already running (pid {state['pid']})")
            return state
        stop(state_dir)  # started by us but not answering: replace it
    state_dir.mkdir(parents=True, exist_ok=True)
    log = (state_dir / LOG_FILE).open("ab")
    command = [
        ray_executable(),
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
        "--disable-usage-stats",
        "--temp-dir",
        str(temp_dir()),
    ]
    process = subprocess.Popen(
        command,
        stdout=log,
        stderr=subprocess.STDOUT,
        env={**os.environ, **LOOPBACK_ENV},
        start_new_session=True,  # not killed with the caller's terminal; stopped by PID only
    )
    state = {
        "pid": process.pid,
        "gcs_address": f"{HOST}:{port}",
        "dashboard_url": f"http://{HOST}:{dashboard_port}",
        "temp_dir": str(temp_dir()),
        "log": str(state_dir / LOG_FILE),
    }
    (state_dir / STATE_FILE).write_text(json.dumps(state, indent=2))
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            (state_dir / STATE_FILE).unlink(missing_ok=True)
            raise RuntimeError(f"ray start exited with {process.returncode}; see {state['log']}")
        if healthy(state["dashboard_url"]):
            print(f"ray head up (pid {process.pid}): RAY_ADDRESS={state['gcs_address']}, "
                  f"jobs at {state['dashboard_url']}")  # fmt: skip
            return state
        time.sleep(1.0)
    stop(state_dir)
    raise RuntimeError(f"ray head not healthy after {START_TIMEOUT_S:.0f} s; see {state['log']}")


def stop(state_dir: Path) -> None:
    state = read_state(state_dir)
    if state is None:
        print("no ray head started from here")
        return
    pid = state["pid"]
    if alive(pid) and is_our_process(pid):
        os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while alive(pid) and time.monotonic() < deadline:
            # Reap it when it is our own child (the same process started and stops it).
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, os.WNOHANG)
            time.sleep(0.5)
        if alive(pid):
            os.kill(pid, signal.SIGKILL)
        print(f"ray head stopped (pid {pid})")
    (state_dir / STATE_FILE).unlink(missing_ok=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("action", choices=("start", "stop", "status"))
    p.add_argument("--cpus", type=int, default=os.cpu_count())
    p.add_argument("--port", type=int, default=6379)
    p.add_argument("--dashboard-port", type=int, default=8265)
    p.add_argument("--state-dir", type=Path, default=DEFAULT_STATE_DIR)
    args = p.parse_args(argv)
    if args.action == "start":
        try:
            start(args.state_dir, args.cpus, args.port, args.dashboard_port)
        except RuntimeError as error:
            print(f"ray_head: {error}", file=sys.stderr)
            return 1
    elif args.action == "stop":
        stop(args.state_dir)
    else:
        state = read_state(args.state_dir)
        if state is None or not alive(state["pid"]):
            print("not running")
            return 1
        print(json.dumps({**state, "healthy": healthy(state["dashboard_url"])}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
