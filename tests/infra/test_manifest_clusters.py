"""The Ray clusters and images of ``infra/``, checked by reading the files (none is run).

- Every YAML under ``infra/`` parses and is a known kind of file.
- Versions: ``rayVersion``, the Ray base images, the torch pin of the Dockerfiles and the mlflow
  images all match ``pyproject.toml``; the project images are tagged with the project version.
- Ray pods: the head has ``num-cpus: "0"``, every pod mounts ``/dev/shm`` from a memory-backed
  emptyDir, token auth is on; launcher YAMLs pass Ray's own config validation and size
  ``/dev/shm``.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest
from infra_manifests import (
    DOCKERFILES,
    DOCS,
    LOOPBACK_ENV,
    PINS,
    REPO,
    YAML_FILES,
    _compose_files,
    _kube,
    _launcher_configs,
    _mounts,
    _project,
    _project_image,
    _ray_cluster_specs,
    _ray_containers,
    _rel,
    _strings,
)


def test_the_pins_this_file_relies_on_exist() -> None:
    assert {"ray", "torch", "mlflow"} <= PINS.keys(), PINS


def test_every_infra_yaml_parses_and_is_known() -> None:
    assert YAML_FILES, "no YAML under infra/"
    known = {p for p, _ in _launcher_configs()} | {p for p, _ in _compose_files()}
    for path, docs in DOCS.items():
        assert docs, f"{_rel(path)} is empty"
        for doc in docs:
            assert isinstance(doc, dict), f"{_rel(path)}: a document is not a mapping"
            if path not in known:
                assert {"apiVersion", "kind", "metadata"} <= doc.keys(), _rel(path)


# --- versions and images ---------------------------------------------------------------------


def _dockerfile_instructions(path: Path) -> list[tuple[str, str]]:
    """``(INSTRUCTION, arguments)`` with line continuations joined and comments dropped."""
    lines = [line for line in path.read_text().splitlines() if not line.lstrip().startswith("#")]
    joined = re.sub(r"\\\n", " ", "\n".join(lines))
    return [
        (parts[0].upper(), parts[1] if len(parts) > 1 else "")
        for parts in (line.strip().split(None, 1) for line in joined.splitlines() if line.strip())
    ]


def test_the_docker_images_exist_for_both_kinds() -> None:
    assert {p.name for p in DOCKERFILES} == {"Dockerfile.cpu", "Dockerfile.cuda"}


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_dockerfile_pins_ray_torch_and_leaves_loopback_alone(dockerfile: Path) -> None:
    kind = dockerfile.suffix.lstrip(".")
    instructions = _dockerfile_instructions(dockerfile)
    bases = [args.split()[0] for op, args in instructions if op == "FROM"]
    ray_base = bases[-1]  # the final stage
    match = re.fullmatch(r"rayproject/ray:(?P<ray>[^-]+)-py3(?P<minor>\d+)-(?P<plat>\w+)", ray_base)
    assert match, f"{dockerfile.name}: the final stage is not a rayproject/ray image: {ray_base}"
    assert match["ray"] == PINS["ray"], f"{dockerfile.name}: Ray {match['ray']} != {PINS['ray']}"
    minimum = int(re.search(r"3\.(\d+)", _project()["requires-python"])[1])
    assert int(match["minor"]) >= minimum, f"{dockerfile.name}: Python 3.{match['minor']}"
    expected = r"cpu" if kind == "cpu" else r"cu\d+"
    assert re.fullmatch(expected, match["plat"]), f"{dockerfile.name}: platform {match['plat']}"
    text = dockerfile.read_text()
    torch_pins = set(re.findall(r"\btorch==([\w.+]+)", text))
    assert torch_pins == {PINS["torch"]}, f"{dockerfile.name}: torch pins {torch_pins}"
    index = re.search(r"ARG TORCH_INDEX_URL=(\S+)", text)
    assert index, f"{dockerfile.name}: no TORCH_INDEX_URL"
    assert re.fullmatch(rf"https://download\.pytorch\.org/whl/{expected}", index[1]), index[1]
    assert '--index-url "${TORCH_INDEX_URL}" torch==' in text, dockerfile.name
    for op, args in instructions:
        assert not (op in {"ENV", "ARG"} and LOOPBACK_ENV in args), (
            f"{dockerfile.name}: {op} {LOOPBACK_ENV}: a cluster must bind its real IPs"
        )


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_dockerfile_copies_only_existing_allowed_paths(dockerfile: Path) -> None:
    allowed = [
        line[1:].strip()
        for line in Path(f"{dockerfile}.dockerignore").read_text().splitlines()
        if line.startswith("!")
    ]
    copied = []
    for op, args in _dockerfile_instructions(dockerfile):
        if op == "COPY" and "--from=" not in args:
            copied += args.split()[:-1]
    assert copied, f"{dockerfile.name} copies nothing from the context"
    for source in copied:
        assert (REPO / source).exists(), f"{dockerfile.name}: COPY {source}: no such path"
        assert any(source == a or source.startswith(a + "/") for a in allowed), (
            f"{dockerfile.name}: COPY {source} but {dockerfile.name}.dockerignore leaves it out"
        )


def _workdir() -> str:
    workdirs = {
        [args for op, args in _dockerfile_instructions(path) if op == "WORKDIR"][-1]
        for path in DOCKERFILES
    }
    assert len(workdirs) == 1, workdirs
    return workdirs.pop()


def test_ray_clusters_run_the_pinned_ray_with_token_auth() -> None:
    specs = list(_ray_cluster_specs())
    assert specs
    for where, spec in specs:
        assert spec["rayVersion"] == PINS["ray"], f"{where}: rayVersion {spec['rayVersion']}"
        assert spec.get("authOptions", {}).get("mode") == "token", f"{where}: no token auth"
    for path, doc in [*_kube("RayCluster"), *_kube("RayJob")]:
        assert doc["apiVersion"] == "ray.io/v1", _rel(path)


def test_ray_heads_take_no_work() -> None:
    for where, spec in _ray_cluster_specs():
        params = spec["headGroupSpec"]["rayStartParams"]
        # A string: KubeRay's rayStartParams is a map of strings.
        assert params.get("num-cpus") == "0", f"{where}: head rayStartParams {params}"


def test_ray_pods_have_memory_backed_shm_our_image_and_the_workdir() -> None:
    workdir = _workdir()
    for where, container, pod, _ in _ray_containers():
        volume = _mounts(container, pod).get("/dev/shm")
        assert volume, f"{where}: no /dev/shm mount"
        assert volume.get("emptyDir", {}).get("medium") == "Memory", f"{where}: /dev/shm {volume}"
        kind = _project_image(container["image"], where)
        gpus = container.get("resources", {}).get("limits", {}).get("nvidia.com/gpu")
        if gpus:
            assert kind == "cuda", f"{where}: a GPU worker on the {kind} image"
        assert container.get("workingDir") == workdir, (
            f"{where}: workingDir must be the image's WORKDIR {workdir}: entrypoints are "
            "`python jobs/NAME.py`"
        )


def test_gpu_worker_groups_exist_and_mount_shm() -> None:
    gpu_groups = 0
    for where, container, pod, is_head in _ray_containers():
        if container.get("resources", {}).get("limits", {}).get("nvidia.com/gpu") and not is_head:
            gpu_groups += 1
            assert "/dev/shm" in _mounts(container, pod), where
    assert gpu_groups, "no GPU worker group in infra/kuberay"


def test_rayjobs_submit_as_k8s_jobs_and_clean_up() -> None:
    jobs = list(_kube("RayJob"))
    assert len(jobs) >= 4
    for path, doc in jobs:
        spec, where = doc["spec"], f"{_rel(path)}:{doc['metadata']['name']}"
        assert spec["submissionMode"] == "K8sJobMode", where
        assert spec["shutdownAfterJobFinishes"] is True, where
        assert isinstance(spec["ttlSecondsAfterFinished"], int), where
        assert spec["ttlSecondsAfterFinished"] > 0, where


def test_mlflow_images_match_the_pin() -> None:
    images = []
    for path, docs in DOCS.items():
        for doc in docs:
            for text in _strings(doc):
                images += [(path, m) for m in re.findall(r"ghcr\.io/mlflow/mlflow:(\S+)", text)]
    assert images, "no mlflow image under infra/"
    for path, tag in images:
        assert tag in {f"v{PINS['mlflow']}", f"v{PINS['mlflow']}-full"}, f"{_rel(path)}: {tag}"


# --- the cluster launcher --------------------------------------------------------------------


@pytest.mark.parametrize("config", _launcher_configs(), ids=lambda c: c[0].name)
def test_launcher_config_passes_ray_validation(config: tuple[Path, dict]) -> None:
    from ray.autoscaler._private.util import prepare_config, validate_config

    path, cfg = config
    validate_config(prepare_config(copy.deepcopy(cfg)))
    where = _rel(path)
    docker = cfg["docker"]
    assert _project_image(docker["image"], where) == "cuda"
    for role in ("head", "worker"):
        options = [*docker.get("run_options", []), *docker.get(f"{role}_run_options", [])]
        assert any(o.startswith("--shm-size") for o in options), f"{where}: {role} /dev/shm"
    commands = " ".join(cfg.get("head_start_ray_commands", []))
    head = cfg.get("available_node_types", {}).get(cfg.get("head_node_type"), {})
    assert head.get("resources", {}).get("CPU") == 0 or re.search(r"--num-cpus[= ]0\b", commands), (
        f"{where}: the head must take no work (CPU 0)"
    )
    assert cfg.get("auth_mode", "token") == "token", where


def test_both_launcher_providers_are_there() -> None:
    providers = {cfg["provider"]["type"] for _, cfg in _launcher_configs()}
    assert providers == {"aws", "local"}, providers
    for _, cfg in _launcher_configs():
        if cfg["provider"]["type"] == "local":
            assert cfg["provider"]["head_ip"]
            assert cfg["provider"]["worker_ips"]
