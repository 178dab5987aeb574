"""An S3-compatible object store on 127.0.0.1 (moto's server mode): start, stop, status.

    python infra/local/s3_server.py start [--port 5611] [--bucket twostream]
    eval "$(python infra/local/s3_server.py env)"   # AWS_* variables for clients
    python jobs/ingest.py ... --out s3://twostream/shards
    python infra/local/s3_server.py stop

For the object-storage path of ingest and training without a cloud account: the same
``s3://`` code paths (pyarrow's S3 filesystem) run against it, configured only through the
standard environment (``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``,
``AWS_DEFAULT_REGION``). Data lives in the server's memory and is gone when it stops. ``start``
creates the bucket and is idempotent; ``stop`` stops only the server it started.
"""

from __future__ import annotations

import argparse
import sys
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import service

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_STATE_DIR = REPO_ROOT / "data" / "local" / "s3"
NAME = "s3-server"
HOST = "127.0.0.1"
MARKER = ("moto_server",)
# moto accepts any credentials; clients still need some to sign requests.
CREDENTIALS = {
    "AWS_ACCESS_KEY_ID": "local-test",
    "AWS_SECRET_ACCESS_KEY": "local-test-secret",
    "AWS_DEFAULT_REGION": "us-east-1",
}


def client_env(state: dict) -> dict[str, str]:
    """The environment a client needs to use this store through any S3 SDK."""
    return {"AWS_ENDPOINT_URL": state["endpoint"], **CREDENTIALS}


def healthy(state: dict) -> bool:
    return service.http_ok(f"{state['endpoint']}/moto-api/")


def create_bucket(endpoint: str, bucket: str) -> None:
    """PUT /<bucket> (moto needs no signature for it); an existing bucket is fine."""
    request = urllib.request.Request(f"{endpoint}/{bucket}", method="PUT")
    with urllib.request.urlopen(request, timeout=10) as response:
        if response.status != 200:
            raise RuntimeError(f"creating bucket {bucket} returned {response.status}")


def start(state_dir: Path, port: int, bucket: str) -> dict:
    command = [service.executable("moto_server"), "-H", HOST, "-p", str(port)]
    state = service.start(
        state_dir,
        NAME,
        command,
        marker=MARKER,
        healthy=healthy,
        info={"endpoint": f"http://{HOST}:{port}", "bucket": bucket},
        group=True,
    )
    create_bucket(state["endpoint"], bucket)
    print(f"s3 server up (pid {state['pid']}): AWS_ENDPOINT_URL={state['endpoint']}, "
          f"bucket s3://{bucket}")  # fmt: skip
    return state


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("action", choices=("start", "stop", "status", "env"))
    p.add_argument("--port", type=int, default=5611)
    p.add_argument("--bucket", default="twostream")
    p.add_argument("--state-dir", type=Path, default=DEFAULT_STATE_DIR)
    args = p.parse_args(argv)
    if args.action == "start":
        try:
            start(args.state_dir, args.port, args.bucket)
        except RuntimeError as error:
            print(f"s3_server: {error}", file=sys.stderr)
            return 1
        return 0
    if args.action == "stop":
        stopped = service.stop(args.state_dir, NAME, marker=MARKER, group=True)
        print("s3 server stopped" if stopped else "no s3 server started from here")
        return 0
    if args.action == "status":
        return service.print_status(args.state_dir, NAME, healthy)
    state = service.running(args.state_dir, NAME)
    if state is None:
        print("not running", file=sys.stderr)
        return 1
    print("\n".join(f"export {k}={v}" for k, v in client_env(state).items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
