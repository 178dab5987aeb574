"""The ``infra/`` files as the manifest tests (``tests/infra/test_manifest_*.py``) read them:
every YAML document loaded once, the pins of ``pyproject.toml``, and the walks over the Kubernetes
objects, Ray clusters, pods and containers that those tests check.

None of the files is run (no Kubernetes, no cloud, no Docker), so every promise they make is
tested against the code and the pins.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
INFRA = REPO / "infra"
DOCKER = INFRA / "docker"
DOCKERFILES = sorted(p for p in DOCKER.glob("Dockerfile.*") if p.suffix != ".dockerignore")
YAML_FILES = sorted([*INFRA.rglob("*.yaml"), *INFRA.rglob("*.yml")])
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
PROJECT_IMAGE = re.compile(r"^(?P<repo>[^\s:]+/twostream):(?P<version>[^-\s]+)-(?P<kind>\w+)$")


# --- what the repository pins ----------------------------------------------------------------


def _project() -> dict[str, Any]:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def _pins() -> dict[str, str]:
    pins = {}
    for requirement in _project()["dependencies"]:
        match = re.fullmatch(r"([A-Za-z0-9_.-]+)(?:\[[^\]]*\])?==(\S+)", requirement.strip())
        if match:
            pins[match[1].lower()] = match[2]
    return pins


PINS = _pins()
VERSION = _project()["version"]


# --- loading ---------------------------------------------------------------------------------


def _load(path: Path) -> list[Any]:
    return [doc for doc in yaml.safe_load_all(path.read_text()) if doc is not None]


DOCS = {path: _load(path) for path in YAML_FILES}


def _rel(path: Path) -> str:
    return str(path.relative_to(REPO))


def _kube(kind: str) -> Iterator[tuple[Path, dict]]:
    for path, docs in DOCS.items():
        for doc in docs:
            if isinstance(doc, dict) and doc.get("kind") == kind:
                yield path, doc


def _ray_cluster_specs() -> Iterator[tuple[str, dict]]:
    """``(where, RayClusterSpec)`` of every RayCluster and every RayJob's own cluster."""
    for path, doc in _kube("RayCluster"):
        yield f"{_rel(path)}:{doc['metadata']['name']}", doc["spec"]
    for path, doc in _kube("RayJob"):
        yield f"{_rel(path)}:{doc['metadata']['name']}", doc["spec"]["rayClusterSpec"]


def _groups(spec: dict) -> Iterator[tuple[str, dict]]:
    """``(name, group)`` of the head group and each worker group of a RayClusterSpec."""
    yield "head", spec["headGroupSpec"]
    for group in spec.get("workerGroupSpecs", []):
        yield group["groupName"], group


def _containers(pod_spec: dict) -> list[dict]:
    return [*pod_spec.get("initContainers", []), *pod_spec.get("containers", [])]


def _k8s_containers() -> Iterator[tuple[str, dict]]:
    """Every container of every pod template under infra/ (Ray, Deployment, Job)."""
    for where, spec in _ray_cluster_specs():
        for name, group in _groups(spec):
            for container in _containers(group["template"]["spec"]):
                yield f"{where}/{name}", container
    for kind in ("Deployment", "Job", "StatefulSet", "DaemonSet"):
        for path, doc in _kube(kind):
            for container in _containers(doc["spec"]["template"]["spec"]):
                yield f"{_rel(path)}:{doc['metadata']['name']}", container


def _ray_containers() -> Iterator[tuple[str, dict, dict, bool]]:
    """``(where, container, pod spec, is_head)`` of every Ray container (the first of a pod)."""
    for where, spec in _ray_cluster_specs():
        for name, group in _groups(spec):
            pod = group["template"]["spec"]
            yield f"{where}/{name}", pod["containers"][0], pod, name == "head"


def _strings(node: Any) -> Iterator[str]:
    """Every string of a YAML tree, plus each list of strings joined (command arrays)."""
    if isinstance(node, str):
        yield node
    elif isinstance(node, dict):
        for value in node.values():
            yield from _strings(value)
    elif isinstance(node, list):
        if node and all(isinstance(item, str) for item in node):
            yield " ".join(node)
        for item in node:
            yield from _strings(item)


def _launcher_configs() -> list[tuple[Path, dict]]:
    """Ray cluster launcher YAMLs (``ray up``): one document with a cluster name and provider."""
    return [
        (path, docs[0])
        for path, docs in DOCS.items()
        if len(docs) == 1 and {"cluster_name", "provider"} <= docs[0].keys()
    ]


def _compose_files() -> list[tuple[Path, dict]]:
    return [(p, d[0]) for p, d in DOCS.items() if len(d) == 1 and "services" in d[0]]


def _mounts(container: dict, pod: dict) -> dict[str, dict]:
    volumes = {volume["name"]: volume for volume in pod.get("volumes", [])}
    return {m["mountPath"]: volumes[m["name"]] for m in container.get("volumeMounts", [])}


def _project_image(image: str, where: str) -> str:
    match = PROJECT_IMAGE.fullmatch(image)
    assert match, f"{where}: {image} is not <registry>/twostream:<version>-<kind>"
    assert match["version"] == VERSION, f"{where}: {image} is not version {VERSION}"
    assert (DOCKER / f"Dockerfile.{match['kind']}").is_file(), f"{where}: no Dockerfile for {image}"
    return match["kind"]
