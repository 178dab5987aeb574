"""The side of the mlflow store that needs no mlflow: where the store is (URI resolution, the
embedded sqlite database and its artifact folder, a server's health check, the dashboard
command) and what it accepts (mlflow 3.18's key characters, value lengths and batch sizes).

``pipeline.tracking``, the one module that imports mlflow, re-exports what its callers use as
``tracking.<name>``.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_STORE_DIR = REPO_ROOT / "data" / "mlflow"
DEFAULT_DB_FILE = "mlflow.db"
ARTIFACTS_DIR = "artifacts"  # beside the sqlite file, for every sqlite store
TRACKING_URI_ENV = "MLFLOW_TRACKING_URI"
SQLITE_PREFIX = "sqlite:///"
HTTP_SCHEMES = ("http", "https")
HEALTH_PATH = "/health"
HEALTH_TIMEOUT_S = 5.0
DASHBOARD_HOST = "127.0.0.1"
DASHBOARD_PORT = 5000

# mlflow 3.18 limits (mlflow/utils/validation.py): exceeding them makes the store raise.
MAX_PARAMS_TAGS_PER_BATCH = 100
MAX_METRICS_PER_BATCH = 1000
MAX_PARAM_VALUE_CHARS = 6000
MAX_TAG_VALUE_CHARS = 8000
MAX_DATASET_DIGEST_CHARS = 36

# Characters mlflow accepts in param and metric keys on POSIX (validate_param_and_metric_name).
_KEY_UNSAFE = re.compile(r"[^/\w.\- :]")
# One path component of a key: no slash (it would nest) and no colon (Windows rejects it).
_COMPONENT_UNSAFE = re.compile(r"[^A-Za-z0-9_.\- ]")
_FILE_STORE_HINT = "use an absolute sqlite:////abs/path/mlflow.db or an http(s) server"


class TrackingStoreUnreachableError(RuntimeError):
    """The tracking server did not answer its health check."""


# --- store resolution and setup ------------------------------------------------------------


# Where `ray job submit --working-dir` unpacks the code: a store there vanishes with the job.
RAY_WORKING_DIR_MARKER = "runtime_resources"


def default_tracking_uri() -> str:
    """The embedded store: ``sqlite:////<repo>/data/mlflow/mlflow.db``.

    Raises:
        ValueError: the code runs from a Ray job's temporary working_dir copy, where the
            embedded store would be deleted with the job (docs/ecosystem.md #22).
    """
    if RAY_WORKING_DIR_MARKER in DEFAULT_STORE_DIR.parts:
        raise ValueError(
            f"this code runs from a Ray job's temporary working_dir "
            f"({DEFAULT_STORE_DIR.parent.parent}); set {TRACKING_URI_ENV} (an "
            "absolute sqlite://// path or a tracking server) so runs are kept"
        )
    return f"{SQLITE_PREFIX}{DEFAULT_STORE_DIR / DEFAULT_DB_FILE}"


def resolve_tracking_uri(explicit: str | None = None) -> str:
    """``explicit``, else ``$MLFLOW_TRACKING_URI``, else the embedded default store.

    A relative sqlite path is made absolute against the current directory now, because a Ray
    job's CWD is temporary (docs/ecosystem.md #25). File-store locations are refused: mlflow 3.18
    raises on them anyway, later and less clearly.
    """
    uri = explicit or os.environ.get(TRACKING_URI_ENV) or default_tracking_uri()
    if _is_file_store(uri):
        raise ValueError(f"{uri!r} is an mlflow file store, which 3.18 refuses: {_FILE_STORE_HINT}")
    path = sqlite_path(uri)
    if path is not None and not path.is_absolute():
        query = uri.partition("?")[2]
        uri = f"{SQLITE_PREFIX}{path.resolve()}" + (f"?{query}" if query else "")
    return uri


def _is_file_store(uri: str) -> bool:
    scheme = urlparse(uri).scheme
    return scheme == "file" or (scheme == "" and uri.startswith(("/", "./", "../", "mlruns")))


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (possibly relative), or None for other stores."""
    if not uri.startswith(SQLITE_PREFIX):
        return None
    return Path(uri[len(SQLITE_PREFIX) :].partition("?")[0])


def artifact_root(uri: str) -> Path | None:
    """Where a sqlite store keeps artifacts (``<db dir>/artifacts``); None for other stores.

    A server decides its own (``mlflow-artifacts:/`` proxied to ``--artifacts-destination``).
    """
    path = sqlite_path(uri)
    return None if path is None else path.resolve().parent / ARTIFACTS_DIR


def _check_server(uri: str) -> None:
    url = uri.rstrip("/") + HEALTH_PATH
    try:
        with urllib.request.urlopen(url, timeout=HEALTH_TIMEOUT_S) as response:
            status = response.status
    except (urllib.error.URLError, OSError) as error:
        reason = getattr(error, "reason", error)
        raise TrackingStoreUnreachableError(
            f"tracking server at {uri} is unreachable ({reason})"
        ) from error
    if status != 200:
        raise TrackingStoreUnreachableError(
            f"tracking server at {uri} is unreachable (GET {url} returned {status})"
        )


def dashboard_command(uri: str) -> str:
    """The shell command that opens the mlflow UI on this store (a URL for a server)."""
    if urlparse(uri).scheme in HTTP_SCHEMES:
        return f"open {uri} in a browser"
    executable = Path(sys.executable).with_name("mlflow")
    parts = [str(executable) if executable.exists() else "mlflow", "ui"]
    parts += ["--backend-store-uri", uri]
    root = artifact_root(uri)
    if root is not None:
        # Without it, artifacts of experiments created in the UI land in ./mlartifacts.
        parts += ["--artifacts-destination", str(root)]
    # Two web workers, not mlflow's four: this is one person's dashboard, and four processes
    # importing mlflow take a long while to start on a laptop already busy training.
    parts += ["--host", DASHBOARD_HOST, "--port", str(DASHBOARD_PORT), "--workers", "2"]
    return shlex.join(parts)


# --- keys and values -----------------------------------------------------------------------


def sanitize_key(name: str) -> str:
    """``name`` with characters mlflow rejects in param/metric keys replaced by ``_``."""
    return _KEY_UNSAFE.sub("_", name)


def _component(name: str) -> str:
    """``name`` as one key or path component: no slashes, never ``.`` or ``..``."""
    safe = _COMPONENT_UNSAFE.sub("-", name)
    return safe if safe.strip(".") else f"_{safe}"


def flatten_params(params: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested mappings as dotted keys; every value as a string (lists and tuples as JSON)."""
    flat: dict[str, str] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_params(value, prefix=f"{name}."))
        elif isinstance(value, list | tuple):
            flat[name] = json.dumps(value, default=str)
        else:
            flat[name] = str(value)
    return flat


def _split_long(key: str, value: str) -> Iterator[tuple[str, str]]:
    # A param value over mlflow's limit makes the store raise: split it into numbered parts
    # rather than lose its tail.
    if len(value) <= MAX_PARAM_VALUE_CHARS:
        yield key, value
        return
    for part, start in enumerate(range(0, len(value), MAX_PARAM_VALUE_CHARS)):
        yield f"{key}.part{part}", value[start : start + MAX_PARAM_VALUE_CHARS]


def _batches(items: list[Any], size: int) -> Iterator[list[Any]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def _now_ms() -> int:
    return int(time.time() * 1000)
