"""A local server process we start, health-check and stop by PID: the shared part of the
``infra/local`` scripts (Ray head, mlflow tracking server).

``start`` is idempotent: a healthy server this state file recorded is reused; one that does not
answer is replaced. The server runs in its own session (a closed terminal does not kill it) and
logs to ``<state dir>/<name>.log``. ``stop`` signals only the recorded PID, and only while that
PID still runs the recorded command (a reused PID is never killed), then waits for it.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

STOP_TIMEOUT_S = 60.0
POLL_S = 1.0


def executable(name: str) -> str:
    """The console script ``name`` of this Python's environment, else from ``PATH``."""
    beside = Path(sys.executable).with_name(name)
    return str(beside) if beside.exists() else name


def read_state(state_dir: Path, name: str) -> dict | None:
    path = state_dir / f"{name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def running(state_dir: Path, name: str) -> dict | None:
    """The recorded state while its process is alive, else None."""
    state = read_state(state_dir, name)
    return state if state is not None and alive(state["pid"]) else None


def print_status(state_dir: Path, name: str, healthy: Callable[[dict], bool]) -> int:
    """Print the state and health as JSON (exit code 0), or "not running" (1)."""
    state = running(state_dir, name)
    if state is None:
        print("not running")
        return 1
    print(json.dumps({**state, "healthy": healthy(state)}, indent=2))
    return 0


def runs_command(pid: int, marker: Sequence[str]) -> bool:
    """``pid`` is alive and its command line contains every string of ``marker``."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return False
    return all(any(m in part for part in cmdline) for m in marker)


def http_status(url: str, headers: Mapping[str, str] | None = None) -> int | None:
    """The HTTP status of a GET, or None when nothing answers."""
    request = urllib.request.Request(url, headers=dict(headers or {}))
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status
    except urllib.error.HTTPError as error:
        return error.code
    except (urllib.error.URLError, OSError):
        return None


def http_ok(url: str, headers: Mapping[str, str] | None = None) -> bool:
    return http_status(url, headers) == 200


def start(
    state_dir: Path,
    name: str,
    command: Sequence[str],
    *,
    marker: Sequence[str],
    healthy: Callable[[dict], bool],
    info: Mapping[str, str],
    env: Mapping[str, str] | None = None,
    timeout_s: float = 90.0,
    group: bool = False,
) -> dict:
    """Start ``command`` (or reuse the healthy one recorded) and wait until ``healthy(state)``.

    Returns the state: ``pid``, ``log`` and ``info``'s entries.

    Raises:
        RuntimeError: it exited or did not become healthy in time (naming the log).
    """
    state = read_state(state_dir, name)
    if state and alive(state["pid"]) and runs_command(state["pid"], marker):
        if healthy(state):
            print(f"{name} already running (pid {state['pid']})")
            return state
        stop(state_dir, name, marker=marker, group=group)
    state_dir.mkdir(parents=True, exist_ok=True)
    log_path = state_dir / f"{name}.log"
    with log_path.open("ab") as log:
        process = subprocess.Popen(
            list(command),
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
            start_new_session=True,
        )
    state = {"pid": process.pid, "log": str(log_path), **info}
    (state_dir / f"{name}.json").write_text(json.dumps(state, indent=2))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            (state_dir / f"{name}.json").unlink(missing_ok=True)
            raise RuntimeError(
                f"{name} exited with {process.returncode}; see {log_path}" + _tail(log_path)
            )
        try:
            if healthy(state):
                return state
        except Exception:
            # A health check that can tell what is wrong (a refused auth token) says so; the
            # process it started must not outlive the error.
            stop(state_dir, name, marker=marker, group=group)
            raise
        time.sleep(POLL_S)
    stop(state_dir, name, marker=marker, group=group)
    raise RuntimeError(
        f"{name} not healthy after {timeout_s:.0f} s; see {log_path}" + _tail(log_path)
    )


def _tail(log_path: Path, chars: int = 3000) -> str:
    """The end of a server's log, for an error read where the log is gone (CI, temp dirs)."""
    return ", which ends:\n" + log_path.read_text(errors="replace")[-chars:]


def stop(state_dir: Path, name: str, *, marker: Sequence[str], group: bool = False) -> bool:
    """SIGTERM the recorded process (SIGKILL after a timeout); True if one was stopped.

    ``group``: signal its whole process group (a server whose workers do not stop with it);
    otherwise the process alone (``ray start --block`` drains and stops its own children).
    """
    state = read_state(state_dir, name)
    if state is None:
        return False
    pid = state["pid"]
    stopped = False
    if alive(pid) and runs_command(pid, marker):
        send = os.killpg if group else os.kill
        send(pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while alive(pid) and time.monotonic() < deadline:
            # Reap it when it is our own child (the same process started and stops it).
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, os.WNOHANG)
            time.sleep(0.5)
        if alive(pid):
            send(pid, signal.SIGKILL)
        stopped = True
    (state_dir / f"{name}.json").unlink(missing_ok=True)
    return stopped
