"""The result lines a finished training job prints on stdout, and their one reader.

Progress and diagnostics go to stderr; these lines are for scripts (the demo, the learning
benchmark) that run ``jobs/pretrain.py`` / ``jobs/finetune.py`` as processes. No heavy imports:
the demo reads them without loading torch or Ray.
"""

from __future__ import annotations

RESULT_CHECKPOINT = "checkpoint: "  # the last checkpoint's path
RESULT_BEST = "best checkpoint: "  # the kept checkpoint of lowest validation loss
RESULT_RUN = "mlflow: run "  # "<run id>; models <uris>"
RESULT_STOPPED = "stopped: "  # why a run stopped early (training collapsed); then its last
# checkpoint (RESULT_CHECKPOINT, "none" if it wrote none) and run (RESULT_RUN)


def job_result(stdout: str) -> dict[str, str]:
    """``checkpoint``, ``best_checkpoint``, ``run_id`` and ``stopped`` (those printed) of a
    job's stdout."""
    found: dict[str, str] = {}
    for line in stdout.splitlines():
        for key, prefix in (
            ("checkpoint", RESULT_CHECKPOINT),
            ("best_checkpoint", RESULT_BEST),
            ("run_id", RESULT_RUN),
            ("stopped", RESULT_STOPPED),
        ):
            if line.startswith(prefix):
                value = line.removeprefix(prefix)
                found[key] = value.split(";")[0] if key == "run_id" else value
    return found
