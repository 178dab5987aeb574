"""The mlflow servers of ``infra/``, checked by reading the files (none is run): Postgres
behind a schema upgrade, S3 artifacts, and a tracking URI on every Ray pod that reaches the mlflow
Service and passes its ``--allowed-hosts``.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlparse

from infra_manifests import _compose_files, _kube, _ray_containers, _strings

# Every Postgres URI names its driver: SQLAlchemy 2.1, which mlflow 3.18 installs, reads a bare
# postgresql:// as psycopg 3, and mlflow's -full image has psycopg2 only
# (tests/infra/test_mlflow_postgres.py runs these URIs against a real Postgres).
POSTGRES_URI_PREFIX = "postgresql+psycopg2://"


def _flag(argv: list[str], flag: str) -> str | None:
    return argv[argv.index(flag) + 1] if flag in argv else None


def test_compose_runs_mlflow_on_postgres_after_its_schema_upgrade() -> None:
    (_, compose), *more = _compose_files()
    assert not more
    services = compose["services"]
    server = services["mlflow"]
    argv = server["command"]
    assert argv[:2] == ["mlflow", "server"], argv
    assert _flag(argv, "--backend-store-uri").startswith(POSTGRES_URI_PREFIX)
    assert _flag(argv, "--artifacts-destination").startswith("s3://")
    assert _flag(argv, "--host") == "0.0.0.0"
    assert _flag(argv, "--allowed-hosts")
    upgrade = next(n for n, s in services.items() if "mlflow db upgrade" in str(s.get("command")))
    assert server["depends_on"][upgrade]["condition"] == "service_completed_successfully"
    database = next(name for name, s in services.items() if s["image"].startswith("postgres"))
    assert services[upgrade]["depends_on"][database]["condition"] == "service_healthy"
    assert services[upgrade]["environment"]["MLFLOW_BACKEND_STORE_URI"].startswith(
        POSTGRES_URI_PREFIX
    )


def _deployment_args(name: str = "mlflow") -> list[str]:
    for _, doc in _kube("Deployment"):
        if doc["metadata"]["name"] == name:
            container = doc["spec"]["template"]["spec"]["containers"][0]
            return [*container.get("command", []), *container.get("args", [])]
    raise AssertionError(f"no Deployment {name}")


def test_k8s_mlflow_upgrades_its_schema_in_a_job_and_serves_postgres_and_s3() -> None:
    upgrades = [
        doc
        for _, doc in _kube("Job")
        if any("mlflow db upgrade" in s for s in _strings(doc["spec"]["template"]))
    ]
    assert len(upgrades) == 1, "one Job must run `mlflow db upgrade`"
    argv = _deployment_args()
    assert argv[:2] == ["mlflow", "server"], argv
    assert _flag(argv, "--backend-store-uri") == "$(MLFLOW_BACKEND_STORE_URI)"
    assert _flag(argv, "--artifacts-destination").startswith("s3://")
    assert _flag(argv, "--host") == "0.0.0.0"
    for doc in [upgrades[0], next(d for _, d in _kube("Deployment"))]:
        env = {e["name"]: e for e in doc["spec"]["template"]["spec"]["containers"][0]["env"]}
        assert "secretKeyRef" in env["MLFLOW_BACKEND_STORE_URI"]["valueFrom"]
    stores = [d["stringData"]["backend-store-uri"] for _, d in _kube("Secret")
              if "backend-store-uri" in d.get("stringData", {})]  # fmt: skip
    assert stores and all(uri.startswith(POSTGRES_URI_PREFIX) for uri in stores), stores


def _mlflow_host_check() -> Callable[[list[str], str], bool]:
    """mlflow's own Host-header check, loaded from its file: importing ``mlflow.server`` would
    build the Flask app and the SQL store (a second of this file's budget)."""
    import mlflow

    path = Path(mlflow.__file__).parent / "server" / "security_utils.py"
    spec = importlib.util.spec_from_file_location("_mlflow_security_utils", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.is_allowed_host_header


def test_ray_pods_track_to_the_mlflow_service_and_pass_its_host_check() -> None:
    is_allowed_host_header = _mlflow_host_check()
    allowed = _flag(_deployment_args(), "--allowed-hosts").split(",")
    services = {
        (doc["metadata"]["name"], doc["metadata"]["namespace"]): doc for _, doc in _kube("Service")
    }
    for where, container, _, _ in _ray_containers():
        env = {e["name"]: e for e in container.get("env", [])}
        assert "MLFLOW_TRACKING_URI" in env, f"{where}: no MLFLOW_TRACKING_URI"
        url = urlparse(env["MLFLOW_TRACKING_URI"]["value"])
        name, namespace, *_ = url.hostname.split(".")
        service = services.get((name, namespace))
        assert service, f"{where}: {url.hostname} is no Service under infra/mlflow/k8s"
        assert url.port in {p["port"] for p in service["spec"]["ports"]}, f"{where}: port"
        assert is_allowed_host_header(allowed, url.netloc), (
            f"{where}: the mlflow server's --allowed-hosts refuses Host {url.netloc}"
        )
