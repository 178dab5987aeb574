"""What a user sees: the mlflow dashboard after the demo, in headless Chromium.

Runs the demo (``jobs/demo.py --quick``: the whole pipeline at plumbing size, into a private
folder, store and Ray ports), starts the dashboard with the very command the demo prints, and
loads four pages in Debian's Chromium: the pre-train runs with their metric charts, the
fine-tune run's charts, its logged sample panel (input, inverse depth, warped source,
auto-mask) and the evaluation's trajectory plot. Each page's rendered DOM must hold what a
person looks for there, and its screenshot must not be blank. ``TWOSTREAM_SCREENSHOTS=DIR``
keeps the screenshots (``docs/dashboard.png`` in the README is one of them).

Chromium comes from Debian (``apt-get install chromium``; ``.ci/run`` installs it). Without
it the test skips, unless ``TWOSTREAM_REQUIRE_BROWSER`` is set (CI), where it fails.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port
from mlflow.tracking import MlflowClient
from PIL import Image

from infra.local import service

# The quick demo plus several page loads, each given more time on a busy machine: past the
# suite's 600 s default when the machine is loaded (seen once beside a benchmark run).
pytestmark = [pytest.mark.slow, pytest.mark.ray, pytest.mark.timeout(1800)]

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium")
# The flags Chromium needs here: no sandbox as root, and no background connections, which
# the closed network refuses (env notes).
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
]
PAGE_WAIT_MS = 20_000  # virtual time for the single-page app to fetch and render
DOM_HEIGHT = 5000  # px: tall enough that every chart card of a run is in view
MIN_COLOURS = 200  # a rendered page with charts or a picture; a blank or error page has few


def _chromium(
    profile: Path, url: str, *output: str, wait_ms: int = PAGE_WAIT_MS, height: int = 1000
) -> str:
    result = subprocess.run(
        [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size=1600,{height}",
         f"--virtual-time-budget={wait_ms}", *output, url],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def _rendered(profile: Path, url: str, expected: list[str]) -> tuple[str, int]:
    """The page's DOM once it shows everything ``expected`` (longer waits for a busy
    machine, where the charts' metric fetches take a while); the DOM and the wait used."""
    for wait_ms in (PAGE_WAIT_MS, 3 * PAGE_WAIT_MS, 6 * PAGE_WAIT_MS):
        # A tall window: chart cards render only once scrolled into view.
        dom = _chromium(profile, url, "--dump-dom", wait_ms=wait_ms, height=DOM_HEIGHT)
        if all(text in dom for text in expected):
            break
    return dom, wait_ms


def _require_chromium() -> None:
    if CHROMIUM is not None:
        return
    message = "Debian's chromium is not installed (apt-get install chromium)"
    if os.environ.get("TWOSTREAM_REQUIRE_BROWSER"):
        pytest.fail(message)
    pytest.skip(message)


def _run_of(client: MlflowClient, experiment: str) -> tuple[str, str, str]:
    """(experiment id, run id, run name) of the one run of ``experiment``."""
    found = client.get_experiment_by_name(experiment)
    assert found is not None, f"the demo logged no experiment {experiment!r}"
    (run,) = client.search_runs([found.experiment_id])
    return found.experiment_id, run.info.run_id, run.info.run_name


def test_the_dashboard_shows_the_demo_runs_charts_and_images(tmp_path: Path) -> None:
    _require_chromium()
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["MLFLOW_TRACKING_URI"] = uri
    demo = subprocess.run(
        [sys.executable, "jobs/demo.py", "--quick", "--data", str(tmp_path / "demo"),
         "--ray-port", str(free_port()), "--dashboard-port", str(free_port()),
         "--agent-port", str(free_port())],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=1500, check=False,
    )  # fmt: skip
    assert demo.returncode == 0, demo.stdout[-3000:] + demo.stderr[-3000:]
    # The demo's last line is the command that opens the dashboard: run exactly that.
    command = shlex.split(demo.stdout.strip().splitlines()[-1])
    assert command[1:3] == ["ui", "--backend-store-uri"] and uri in command, command
    port = free_port()
    command[command.index("--port") + 1] = str(port)
    base = f"http://127.0.0.1:{port}"
    services = tmp_path / "services"
    # Web workers start slowly on a busy machine; a UI that exits fails at once, with its log.
    service.start(services, "dashboard", command, marker=["mlflow", "ui"], info={},
                  healthy=lambda _: service.http_ok(base + "/health"), timeout_s=240,
                  group=True)  # fmt: skip
    shots = Path(os.environ.get("TWOSTREAM_SCREENSHOTS", tmp_path / "shots"))
    shots.mkdir(parents=True, exist_ok=True)
    try:
        client = MlflowClient(uri)
        pretrain = _run_of(client, "pretrain-d1m")
        finetune = _run_of(client, "finetune-kitti")
        evaluation = _run_of(client, "evaluate")
        assert client.get_run(finetune[1]).data.tags["init_from_run_id"] == pretrain[1]
        # mlflow's system metrics of rank 0's node, beside the training metrics.
        logged = client.get_run(pretrain[1]).data.metrics
        assert any(key.startswith("system/") and "cpu_utilization" in key for key in logged)
        panels = [a.path for a in client.list_artifacts(finetune[1], "images")]
        panel = next(p for p in panels if p.endswith(".png"))
        plot = "09/odometry.png"
        pages = {
            # The pre-train runs and their metric charts (loss terms, validation metrics).
            "pretrain-runs": (
                f"#/experiments/{pretrain[0]}/runs?compareRunsMode=CHART",
                [pretrain[2], "train/photometric", "val/ate5_mean", "perf/samples_per_s"],
            ),
            # The fine-tune run's charts, in the sections of their prefixes (train, grad, lr,
            # perf, val), with its lineage note to the pre-train.
            "finetune-metrics": (
                f"#/experiments/{finetune[0]}/runs/{finetune[1]}/model-metrics",
                [finetune[2], "train/photometric", "val/abs_rel", "grad/pose_net", "lr/pose_net"],
            ),
            # The logged sample panel: input, inverse depth, warped source, auto-mask.
            "finetune-depth-panel": (
                f"#/experiments/{finetune[0]}/runs/{finetune[1]}/artifacts/{panel}",
                [f'alt="{panel}"'],
            ),
            # The evaluation's trajectory plot against ground truth.
            "evaluate-trajectory": (
                f"#/experiments/{evaluation[0]}/runs/{evaluation[1]}/artifacts/{plot}",
                [f'alt="{plot}"'],
            ),
        }
        profile = tmp_path / "chromium-profile"
        for name, (fragment, expected) in pages.items():
            dom, wait_ms = _rendered(profile, f"{base}/{fragment}", expected)
            missing = [text for text in expected if text not in dom]
            assert not missing, f"{name}: the page does not show {missing}"
            if expected[0].startswith("alt="):  # the picture itself was fetched and shown
                assert 'src="blob:' in dom.split(expected[0], 1)[1][:300], name
            picture = shots / f"{name}.png"
            _chromium(profile, f"{base}/{fragment}", f"--screenshot={picture}", wait_ms=wait_ms)
            pixels = np.asarray(Image.open(picture).convert("RGB")).reshape(-1, 3)
            assert len(np.unique(pixels, axis=0)) > MIN_COLOURS, f"{name}: blank screenshot"
    finally:  # the UI and the job workers it spawned
        service.stop(services, "dashboard", marker=["mlflow", "ui"], group=True)
