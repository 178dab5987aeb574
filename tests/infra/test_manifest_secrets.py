"""Secrets and the loopback switch in ``infra/``, checked by reading the files (none is run).

- Secrets: no literal password, key or token anywhere; values come from ``secretKeyRef`` or
  ``${...}``, and the example Secrets hold only placeholders.
- ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`` (loopback only) is set nowhere on a cluster.
"""

from __future__ import annotations

import re
from collections.abc import Iterator

from infra_manifests import (
    DOCS,
    LOOPBACK_ENV,
    _compose_files,
    _k8s_containers,
    _launcher_configs,
    _rel,
    _strings,
)

PLACEHOLDER = "CHANGE_ME"
SECRET_NAME = re.compile(r"PASSWORD|SECRET|TOKEN|ACCESS_KEY|CREDENTIAL|BACKEND_STORE_URI")
URL_USERINFO = re.compile(r"://(?P<userinfo>[^/@]*)@")


def _env_entries() -> Iterator[tuple[str, dict]]:
    for where, container in _k8s_containers():
        for entry in container.get("env", []):
            yield where, entry


def test_secret_values_come_from_secret_refs() -> None:
    for where, entry in _env_entries():
        if SECRET_NAME.search(entry["name"]):
            assert "value" not in entry, f"{where}: {entry['name']} has a literal value"
            assert "secretKeyRef" in entry.get("valueFrom", {}), f"{where}: {entry['name']}"
    for path, compose in _compose_files():
        for service in compose["services"].values():
            environment = service.get("environment", {})
            for name, value in environment.items():
                if SECRET_NAME.search(name):
                    assert "${" in str(value), f"{_rel(path)}: {name} is a literal"


def test_no_literal_credentials_anywhere() -> None:
    for path, docs in DOCS.items():
        for doc in docs:
            if doc.get("kind") == "Secret":
                assert path.name.endswith(".example.yaml"), f"{_rel(path)}: a real Secret"
                for key, value in {**doc.get("stringData", {}), **doc.get("data", {})}.items():
                    assert PLACEHOLDER in value, f"{_rel(path)}: {key} is not a placeholder"
                    for match in URL_USERINFO.finditer(value):  # the password of a URI
                        assert PLACEHOLDER in match["userinfo"], f"{_rel(path)}: {key}"
                continue
            for text in _strings(doc):
                assert not re.search(r"AKIA[0-9A-Z]{16}|-----BEGIN", text), _rel(path)
                for match in URL_USERINFO.finditer(text):
                    userinfo = match["userinfo"]
                    assert ":" not in userinfo or "$" in userinfo, (
                        f"{_rel(path)}: a password in a URI ({text[:60]}...)"
                    )


def test_loopback_switch_is_set_on_no_cluster() -> None:
    for where, entry in _env_entries():
        assert entry["name"] != LOOPBACK_ENV, f"{where}: {LOOPBACK_ENV} pins Ray to 127.0.0.1"
    for path, cfg in _launcher_configs():
        docker = cfg["docker"]
        texts = [
            *docker.get("run_options", []),
            *docker.get("head_run_options", []),
            *docker.get("worker_run_options", []),
            *cfg.get("head_start_ray_commands", []),
            *cfg.get("worker_start_ray_commands", []),
            *cfg.get("setup_commands", []),
        ]
        assert not any(LOOPBACK_ENV in text for text in texts), _rel(path)
