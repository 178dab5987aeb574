"""A real mlflow tracking server on 127.0.0.1: start, stop, status.

    python infra/local/mlflow_server.py start [--port 5055] [--store DIR]
    MLFLOW_TRACKING_URI=http://127.0.0.1:5055 python jobs/pretrain.py --workers 2 ...
    python infra/local/mlflow_server.py stop

A sqlite backend (``<store>/mlflow.db``, created and migrated by the server itself before it
answers) and an artifact store on disk (``<store>/artifacts``) served through the server
(``--artifacts-destination``: clients upload over HTTP, new experiments get
``mlflow-artifacts:/`` locations), both under ``data/mlflow-server/`` by default. ``start`` waits
for ``/health`` (the server takes about 20 s to come up on 2 cores; docs/ecosystem.md #30) and is
idempotent; ``stop`` stops only the server it started (its process group: the server's
workers). The same jobs use it unchanged through ``MLFLOW_TRACKING_URI``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import service

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_STATE_DIR = REPO_ROOT / "data" / "local" / "mlflow"
DEFAULT_STORE = REPO_ROOT / "data" / "mlflow-server"
NAME = "mlflow-server"
HOST = "127.0.0.1"
MARKER = ("mlflow", "server")


def healthy(state: dict) -> bool:
    return service.http_ok(f"{state['tracking_uri']}/health")


def start(state_dir: Path, port: int, store: Path) -> dict:
    store.mkdir(parents=True, exist_ok=True)
    command = [
        service.executable("mlflow"),
        "server",
        "--backend-store-uri",
        f"sqlite:///{(store / 'mlflow.db').resolve()}",
        "--artifacts-destination",
        str((store / "artifacts").resolve()),
        "--host",
        HOST,
        "--port",
        str(port),
        "--workers",
        "1",
    ]
    state = service.start(
        state_dir,
        NAME,
        command,
        marker=MARKER,
        healthy=healthy,
        info={"tracking_uri": f"http://{HOST}:{port}", "store": str(store.resolve())},
        timeout_s=120.0,
        group=True,
    )
    print(f"mlflow server up (pid {state['pid']}): MLFLOW_TRACKING_URI={state['tracking_uri']}")
    return state


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("action", choices=("start", "stop", "status"))
    p.add_argument("--port", type=int, default=5055)
    p.add_argument("--store", type=Path, default=DEFAULT_STORE)
    p.add_argument("--state-dir", type=Path, default=DEFAULT_STATE_DIR)
    args = p.parse_args(argv)
    if args.action == "start":
        try:
            start(args.state_dir, args.port, args.store)
        except RuntimeError as error:
            print(f"mlflow_server: {error}", file=sys.stderr)
            return 1
    elif args.action == "stop":
        stopped = service.stop(args.state_dir, NAME, marker=MARKER, group=True)
        print("mlflow server stopped" if stopped else "no mlflow server started from here")
    else:
        return service.print_status(args.state_dir, NAME, healthy)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
