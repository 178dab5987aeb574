"""Every job's command line: ``--help`` answers fast under the job's own name, and every flag
has a help line."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
JOBS = ("ingest", "pretrain", "finetune", "evaluate", "infer", "export", "synth", "demo")


def parser_of(job: str) -> argparse.ArgumentParser:
    """The real parser of ``jobs/<job>.py``, built without running the job."""
    if job in ("pretrain", "finetune"):
        from pipeline.training_cli import build_parser

        return build_parser(job, "")
    if job == "ingest":
        from pipeline.ingest_job import build_parser as ingest_parser

        return ingest_parser("")
    if job in ("evaluate", "infer", "synth"):
        module = __import__(f"jobs.{job}", fromlist=["build_parser"])
        return module.build_parser()
    # export and demo build theirs inside main: take it at parse_args.
    module = __import__(f"jobs.{job}", fromlist=["main"])

    class Built(Exception):  # noqa: N818 - a signal, not an error
        parser: argparse.ArgumentParser

    def stop(self: argparse.ArgumentParser, *_: object, **__: object) -> None:
        error = Built()
        error.parser = self
        raise error

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(argparse.ArgumentParser, "parse_args", stop)
        try:
            module.main([])
        except Built as built:
            return built.parser
    raise AssertionError(f"jobs/{job}.py returned without parsing its arguments")


@pytest.mark.parametrize("job", JOBS)
def test_every_flag_has_a_help_line(job: str) -> None:
    parser = parser_of(job)
    assert parser.prog == job
    silent = [
        "/".join(action.option_strings) or action.dest
        for action in parser._actions
        if not isinstance(action, argparse._HelpAction) and not (action.help or "").strip()
    ]
    assert not silent, f"jobs/{job}.py: no help for {silent}"


@pytest.mark.parametrize("job", JOBS)
def test_help_answers_within_seconds_under_the_jobs_name(job: str) -> None:
    started = time.monotonic()
    done = subprocess.run([sys.executable, f"jobs/{job}.py", "--help"], cwd=REPO,
                          capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    seconds = time.monotonic() - started
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"usage: {job} ")
    assert seconds < 5.0, f"jobs/{job}.py --help took {seconds:.1f} s"


def test_infer_writes_out_the_inference_batch_default() -> None:
    from jobs import infer
    from pipeline.inference import DEFAULT_BATCH

    assert infer.BATCH_DEFAULT == DEFAULT_BATCH
