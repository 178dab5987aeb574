"""The cluster files under ``infra/`` checked by reading them: none is run here (no Kubernetes,
no cloud, no Docker), so every promise they make is tested against the code and the pins.

- Every ``python jobs/NAME.py ...`` command in a manifest (and in the infra READMEs) names a job
  that exists and parses with that job's own argparse parser, flag by flag; training commands
  also load their ``--preset``/``--set`` config, split the batch over ``--workers`` and fit the
  GPUs and CPUs of their RayJob's worker groups; their paths are absolute and on a volume that
  every Ray pod of the job mounts.
- Versions: ``rayVersion``, the Ray base images, the torch pin of the Dockerfiles and the mlflow
  images all match ``pyproject.toml``; the project images are tagged with the project version.
- Ray pods: the head has ``num-cpus: "0"``, every pod mounts ``/dev/shm`` from a memory-backed
  emptyDir, token auth is on, the tracking URI reaches the mlflow Service and passes its
  ``--allowed-hosts``; launcher YAMLs pass Ray's own config validation and size ``/dev/shm``.
- Secrets: no literal password, key or token anywhere; values come from ``secretKeyRef`` or
  ``${...}``, and the example Secrets hold only placeholders.
- ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`` (loopback only) is set nowhere on a cluster.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import importlib.util
import io
import re
import shlex
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import pytest
import yaml

from pipeline.config import PRESETS, load_config

REPO = Path(__file__).resolve().parents[2]
INFRA = REPO / "infra"
JOBS = REPO / "jobs"
DOCKER = INFRA / "docker"
DOCKERFILES = sorted(p for p in DOCKER.glob("Dockerfile.*") if p.suffix != ".dockerignore")
READMES = [INFRA / "README.md", DOCKER / "README.md"]
YAML_FILES = sorted([*INFRA.rglob("*.yaml"), *INFRA.rglob("*.yml")])
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
PLACEHOLDER = "CHANGE_ME"
# Every Postgres URI names its driver: SQLAlchemy 2.1, which mlflow 3.18 installs, reads a bare
# postgresql:// as psycopg 3, and mlflow's -full image has psycopg2 only
# (tests/infra/test_mlflow_postgres.py runs these URIs against a real Postgres).
POSTGRES_URI_PREFIX = "postgresql+psycopg2://"
SECRET_NAME = re.compile(r"PASSWORD|SECRET|TOKEN|ACCESS_KEY|CREDENTIAL|BACKEND_STORE_URI")
URL_USERINFO = re.compile(r"://(?P<userinfo>[^/@]*)@")
JOB_COMMAND = re.compile(r"\bpython3?\s+(?:\S*/)?jobs/(?P<job>[A-Za-z_]\w*)\.py(?P<rest>[^\n]*)")
SHELL_OPERATORS = {"&&", "||", ";", "|", ">", ">>", "<", "&"}
TRAINING_STAGES = ("pretrain", "finetune")
PATH_FLAGS = ("--shards", "--storage", "--input", "--out")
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


def test_the_pins_this_file_relies_on_exist() -> None:
    assert {"ray", "torch", "mlflow"} <= PINS.keys(), PINS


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


def test_every_infra_yaml_parses_and_is_known() -> None:
    assert YAML_FILES, "no YAML under infra/"
    known = {p for p, _ in _launcher_configs()} | {p for p, _ in _compose_files()}
    for path, docs in DOCS.items():
        assert docs, f"{_rel(path)} is empty"
        for doc in docs:
            assert isinstance(doc, dict), f"{_rel(path)}: a document is not a mapping"
            if path not in known:
                assert {"apiVersion", "kind", "metadata"} <= doc.keys(), _rel(path)


# --- the job commands ------------------------------------------------------------------------


class _ParserBuilt(Exception):  # noqa: N818 - a signal, not an error
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        super().__init__("parser built")
        self.parser = parser


def _parser_built_by(main: Callable[[list[str]], Any]) -> argparse.ArgumentParser:
    """The parser a job's ``main(argv)`` builds, taken at ``parse_args``, before it acts."""

    def stop(self: argparse.ArgumentParser, *_: Any, **__: Any) -> None:
        raise _ParserBuilt(self)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(argparse.ArgumentParser, "parse_args", stop)
        try:
            main([])
        except _ParserBuilt as built:
            return built.parser
    raise AssertionError(f"{main} returned without parsing its arguments")


_PARSERS: dict[str, argparse.ArgumentParser] = {}


def _parser(job: str) -> argparse.ArgumentParser:
    """The real parser of ``jobs/<job>.py``."""
    if job not in _PARSERS:
        if job in TRAINING_STAGES:
            from pipeline.training_cli import build_parser

            _PARSERS[job] = build_parser(job, "")
        elif job == "ingest":
            from jobs import ingest

            _PARSERS[job] = _parser_built_by(ingest.main)
        elif job == "evaluate":
            from jobs import evaluate

            _PARSERS[job] = evaluate.build_parser()
        else:
            pytest.fail(f"no parser known for jobs/{job}.py: teach _parser() where it is")
    return _PARSERS[job]


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {option for action in parser._actions for option in action.option_strings}


class Command:
    """One ``python jobs/NAME.py ARGS`` found in a file."""

    def __init__(self, where: str, job: str, argv: list[str], doc: dict | None) -> None:
        self.where, self.job, self.argv, self.doc = where, job, argv, doc

    def __repr__(self) -> str:
        return f"{self.where}: jobs/{self.job}.py {shlex.join(self.argv)}"


def _split(rest: str) -> list[str]:
    argv = []
    for token in shlex.split(rest, comments=True):
        if token in SHELL_OPERATORS:
            break
        argv.append(token)
    return argv


def _yaml_commands() -> list[Command]:
    commands = []
    for path, docs in DOCS.items():
        for doc in docs:
            seen = set()
            for text in _strings(doc):
                for match in JOB_COMMAND.finditer(" ".join(text.split())):
                    key = (match["job"], match["rest"].strip())
                    if key not in seen:
                        seen.add(key)
                        argv = _split(match["rest"])
                        commands.append(Command(_rel(path), match["job"], argv, doc))
    return commands


def _code_blocks(text: str) -> Iterator[str]:
    """The fenced shell blocks of a Markdown file (no language, bash, sh or console)."""
    inside, language, lines = False, "", []
    for line in text.splitlines():
        if not line.startswith("```"):
            if inside:
                lines.append(line)
        elif inside:
            if language in {"", "bash", "sh", "console"}:
                yield "\n".join(lines)
            inside, lines = False, []
        else:
            inside, language = True, line[3:].strip()


def _readme_commands() -> list[Command]:
    commands = []
    for path in READMES:
        for block in _code_blocks(path.read_text()):
            for line in block.replace("\\\n", " ").splitlines():
                for match in JOB_COMMAND.finditer(line):
                    commands.append(Command(_rel(path), match["job"], _split(match["rest"]), None))
    return commands


YAML_COMMANDS = _yaml_commands()
README_COMMANDS = _readme_commands()


def test_the_manifests_run_the_pipeline() -> None:
    jobs = {command.job for command in YAML_COMMANDS}
    assert {"ingest", "pretrain", "finetune"} <= jobs, jobs


@pytest.mark.parametrize("command", YAML_COMMANDS + README_COMMANDS, ids=repr)
def test_command_uses_an_existing_job_and_only_its_flags(command: Command) -> None:
    assert (JOBS / f"{command.job}.py").is_file(), f"{command}: no jobs/{command.job}.py"
    parser = _parser(command.job)
    known = _options(parser)
    unknown = [t.split("=")[0] for t in command.argv if t.startswith("--")]
    unknown = [flag for flag in unknown if flag not in known]  # exact: no abbreviations
    assert not unknown, f"{command}: jobs/{command.job}.py has no {unknown}"
    if {"-h", "--help"} & set(command.argv):
        return
    _parse(command)


def _parse(command: Command) -> argparse.Namespace:
    errors = io.StringIO()
    with contextlib.redirect_stderr(errors):
        try:
            return _parser(command.job).parse_args(command.argv)
        except SystemExit:
            pytest.fail(f"{command}: the job's parser refuses it: {errors.getvalue().strip()}")


def _training_commands() -> list[Command]:
    return [
        c
        for c in YAML_COMMANDS + README_COMMANDS
        if c.job in TRAINING_STAGES and not {"-h", "--help"} & set(c.argv)
    ]


@pytest.mark.parametrize("command", _training_commands(), ids=repr)
def test_training_command_config_loads_and_splits_over_its_workers(command: Command) -> None:
    from pipeline.training_job import resolve_preset

    args = _parse(command)
    preset = resolve_preset(args.preset, args.gpus_per_worker)
    assert preset in PRESETS, f"{command}: preset {preset!r} is not in {sorted(PRESETS)}"
    try:
        cfg = load_config(preset, paths=args.config, overrides=args.overrides)
    except ValueError as error:
        pytest.fail(f"{command}: {error}")
    assert cfg.optim.batch_size % args.workers == 0, (
        f"{command}: optim.batch_size {cfg.optim.batch_size} does not split over "
        f"{args.workers} workers (the job refuses it)"
    )


def _quantity(text: Any) -> float:
    """A Kubernetes CPU/GPU quantity (``"32"``, ``500m``, ``4``) as a number."""
    text = str(text)
    return float(text[:-1]) / 1000 if text.endswith("m") else float(text)


def _mounts(container: dict, pod: dict) -> dict[str, dict]:
    volumes = {volume["name"]: volume for volume in pod.get("volumes", [])}
    return {m["mountPath"]: volumes[m["name"]] for m in container.get("volumeMounts", [])}


@pytest.mark.parametrize(
    "command", [c for c in YAML_COMMANDS if c.doc and c.doc.get("kind") == "RayJob"], ids=repr
)
def test_rayjob_entrypoint_fits_its_cluster_and_paths_are_shared(command: Command) -> None:
    args = _parse(command)
    spec = command.doc["spec"]["rayClusterSpec"]
    pods = [group["template"]["spec"] for _, group in _groups(spec)]
    for flag in PATH_FLAGS:
        value = getattr(args, flag[2:].replace("-", "_"), None)
        if value is None or "://" in value:
            continue
        assert value.startswith("/"), f"{command}: {flag} {value} must be absolute"
        for pod in pods:
            container = pod["containers"][0]
            shared = [
                mount
                for mount, volume in _mounts(container, pod).items()
                if "persistentVolumeClaim" in volume and (value + "/").startswith(mount + "/")
            ]
            assert shared, f"{command}: {value} is on no shared volume of {container['name']}"
    if command.job not in TRAINING_STAGES:
        return
    workers = spec.get("workerGroupSpecs", [])
    limits = [(g["template"]["spec"]["containers"][0]["resources"]["limits"], g) for g in workers]
    gpus = sum(_quantity(lim.get("nvidia.com/gpu", 0)) * g["replicas"] for lim, g in limits)
    cpus = sum(_quantity(lim["cpu"]) * g["replicas"] for lim, g in limits)
    assert args.workers * args.gpus_per_worker <= gpus, f"{command}: needs more GPUs than {gpus}"
    assert args.workers * args.cpus_per_worker <= cpus, f"{command}: needs more CPUs than {cpus}"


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


def _project_image(image: str, where: str) -> str:
    match = PROJECT_IMAGE.fullmatch(image)
    assert match, f"{where}: {image} is not <registry>/twostream:<version>-<kind>"
    assert match["version"] == VERSION, f"{where}: {image} is not version {VERSION}"
    assert (DOCKER / f"Dockerfile.{match['kind']}").is_file(), f"{where}: no Dockerfile for {image}"
    return match["kind"]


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


# --- mlflow ----------------------------------------------------------------------------------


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


# --- secrets and the loopback switch ---------------------------------------------------------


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
