"""The job commands of the cluster files under ``infra/``, checked by reading them (none is run).

Every ``python jobs/NAME.py ...`` command in a manifest (and in the infra READMEs) names a job that
exists and parses with that job's own argparse parser, flag by flag; training commands also load
their ``--preset``/``--set`` config, split the batch over ``--workers`` and fit the GPUs and CPUs
of their RayJob's worker groups; their paths are absolute and on a volume that every Ray pod of
the job mounts.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from infra_manifests import DOCKER, DOCS, INFRA, REPO, _groups, _mounts, _rel, _strings

from pipeline.config import PRESETS, load_config

JOBS = REPO / "jobs"
READMES = [INFRA / "README.md", DOCKER / "README.md"]
JOB_COMMAND = re.compile(r"\bpython3?\s+(?:\S*/)?jobs/(?P<job>[A-Za-z_]\w*)\.py(?P<rest>[^\n]*)")
SHELL_OPERATORS = {"&&", "||", ";", "|", ">", ">>", "<", "&"}
TRAINING_STAGES = ("pretrain", "finetune")
PATH_FLAGS = ("--shards", "--storage", "--input", "--out")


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
