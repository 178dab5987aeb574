"""mlflow tracking: store resolution, one-time store setup, a single-writer run API.

This is the only module that imports mlflow (``tests/test_layering.py``). Jobs resolve the
tracking URI on the driver, call :func:`init_store` before any Ray worker starts, and log
through a :class:`Tracker` (or a :class:`NullTracker` for ``--no-mlflow``); an ingest's run
is logged by ``pipeline.ingest_tracking``.

The embedded default store is an absolute sqlite database under ``<repo>/data/mlflow/``
(git-ignored), with artifacts beside it. Never ``./mlruns``: the file store raises in
mlflow 3.18, and mlflow's own default ``sqlite:///mlflow.db`` is relative to the CWD, which is
temporary in a Ray job (docs/ecosystem.md #25).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from mlflow.data.dataset_source_registry import resolve_dataset_source
from mlflow.data.meta_dataset import MetaDataset
from mlflow.entities import DatasetInput, InputTag, Metric, Param, RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from pipeline.tracking_store import (
    DASHBOARD_HOST,
    DASHBOARD_PORT,
    HTTP_SCHEMES,
    MAX_METRICS_PER_BATCH,
    MAX_PARAMS_TAGS_PER_BATCH,
    MAX_TAG_VALUE_CHARS,
    _batches,
    _check_server,
    _component,
    _now_ms,
    _split_long,
    artifact_root,
    flatten_params,
    sanitize_key,
    sqlite_path,
)

# What callers use as ``tracking.<name>`` and this module itself does not.
from pipeline.tracking_store import HEALTH_TIMEOUT_S as HEALTH_TIMEOUT_S
from pipeline.tracking_store import MAX_DATASET_DIGEST_CHARS as MAX_DATASET_DIGEST_CHARS
from pipeline.tracking_store import MAX_PARAM_VALUE_CHARS as MAX_PARAM_VALUE_CHARS
from pipeline.tracking_store import REPO_ROOT as REPO_ROOT
from pipeline.tracking_store import TRACKING_URI_ENV as TRACKING_URI_ENV
from pipeline.tracking_store import TrackingStoreUnreachableError as TrackingStoreUnreachableError
from pipeline.tracking_store import dashboard_command as dashboard_command
from pipeline.tracking_store import default_tracking_uri as default_tracking_uri
from pipeline.tracking_store import resolve_tracking_uri as resolve_tracking_uri

RUN_FINISHED, RUN_FAILED, RUN_RUNNING, RUN_KILLED = "FINISHED", "FAILED", "RUNNING", "KILLED"
DATASET_CONTEXT_TAG = "mlflow.data.context"  # what mlflow.log_input(context=...) sets
INGEST_CONTEXT = "ingest"
SYSTEM_METRICS_INTERVAL_S = 10.0  # mlflow's default sampling interval


# --- store resolution and setup ------------------------------------------------------------


def init_store(uri: str) -> None:
    """Make the store usable: run once on the driver, before any worker starts.

    A fresh sqlite database races on its schema migration when several processes create it
    at once (docs/ecosystem.md #26), so the driver creates it (and its folder) first. A server
    is only health-checked, with a short timeout, so a wrong URI fails before Ray starts.
    """
    if urlparse(uri).scheme in HTTP_SCHEMES:
        _check_server(uri)
        return
    path = sqlite_path(uri)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
    MlflowClient(tracking_uri=uri).search_experiments(max_results=1)  # creates the schema


# The mlflow 3 UI opens an experiment in its GenAI (traces) view unless the experiment says
# it is model training; this is the tag and value its own "Model training" experiments carry.
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"


def get_or_create_experiment(name: str, uri: str) -> str:
    """The id of experiment ``name``, created (or restored, if deleted) when needed, tagged as a
    model-training experiment so that the dashboard opens on its runs and charts.

    On a sqlite store the artifact location is given explicitly, ``<db dir>/artifacts/<name>``:
    mlflow's default is ``./mlruns/<id>`` under the CWD at creation (docs/ecosystem.md #27).
    Names that sanitise alike share a folder, which is harmless: runs nest under their unique
    ids.
    """
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name(name)
    if experiment is not None:
        if experiment.lifecycle_stage == "deleted":
            client.restore_experiment(experiment.experiment_id)
        return experiment.experiment_id
    root = artifact_root(uri)
    location = None if root is None else (root / _component(name)).as_uri()
    try:
        return client.create_experiment(
            name, artifact_location=location, tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND}
        )
    except MlflowException:
        # Another driver created it between our lookup and create.
        experiment = client.get_experiment_by_name(name)
        if experiment is None:
            raise
        return experiment.experiment_id


# --- runs ----------------------------------------------------------------------------------


class Tracker:
    """One mlflow run, written by a single process (the driver or rank 0; docs/ecosystem.md #26).

    ``log_metrics`` never logs a (key, step) twice: it remembers the last step per key, seeded
    from the store on :meth:`resume`, so a retry after a failure restart does not duplicate
    the steps it had already logged (docs/ecosystem.md #3).
    """

    def __init__(self, uri: str) -> None:
        self.uri = uri
        self.client = MlflowClient(tracking_uri=uri)
        self.run_id: str | None = None
        self._last_step: dict[str, int] = {}
        self._system: Any = None

    def start_system_metrics(
        self, node: str | None = None, interval_s: float = SYSTEM_METRICS_INTERVAL_S
    ) -> None:
        """Log mlflow's system metrics of this process's machine every ``interval_s`` seconds
        (``system/cpu_utilization_percentage``, memory, disk, network; GPU where NVML is
        installed), under ``system/<node>/`` when ``node`` is given; a resumed run continues
        after its last system step. Stops by itself when the run stops running."""
        from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor

        self._system = SystemMetricsMonitor(
            self._run(),
            sampling_interval=interval_s,
            resume_logging=True,
            node_id=node,
            tracking_uri=self.uri,
        )
        self._system.start()

    def stop_system_metrics(self) -> None:
        """Stop the system metrics and log the last, partial interval as one more sample, so a
        run shorter than the sampling interval still has one; harmless when none runs."""
        if self._system is None:
            return
        monitor, self._system = self._system, None
        # mlflow's monitor publishes only whole intervals and drops the samples it holds at
        # shutdown: a run that ends within its first 10 s would show no system metrics at all.
        monitor.finish()  # joins the sampling thread, so the monitor is ours alone below
        monitor.collect_metrics()
        monitor.publish_metrics(monitor.aggregate_metrics())
        monitor.mlflow_logger.flush()

    def start(
        self, experiment: str, run_name: str | None = None, tags: Mapping[str, Any] | None = None
    ) -> str:
        """Create a run in ``experiment`` (created if needed); return its id."""
        experiment_id = get_or_create_experiment(experiment, self.uri)
        run = self.client.create_run(experiment_id, run_name=run_name)
        self.run_id, self._last_step = run.info.run_id, {}
        if tags:
            self.set_tags(tags)
        return self.run_id

    def resume(self, run_id: str) -> str:
        """Continue run ``run_id``: mark it running and learn the last step of every metric."""
        run = self.client.get_run(run_id)
        self.run_id = run_id
        self._last_step = {
            key: max(m.step for m in self.client.get_metric_history(run_id, key))
            for key in run.data.metrics
        }
        self.client.update_run(run_id, status=RUN_RUNNING)
        return run_id

    def _run(self) -> str:
        if self.run_id is None:
            raise RuntimeError("no active run: call start() or resume() first")
        return self.run_id

    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log (nested) params as strings, in batches within mlflow's limits."""
        run_id = self._run()
        flat = flatten_params(params)
        entries = [
            Param(sanitize_key(key), part)
            for key, value in flat.items()
            for key, part in _split_long(key, value)
        ]
        for batch in _batches(entries, MAX_PARAMS_TAGS_PER_BATCH):
            self.client.log_batch(run_id, params=batch)

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> dict[str, float]:
        """Log ``metrics`` at ``step``, skipping keys already logged at this or a later step.

        Returns what was logged.
        """
        run_id = self._run()
        fresh = {
            sanitize_key(key): float(value)
            for key, value in metrics.items()
            if self._last_step.get(sanitize_key(key), -1) < step
        }
        timestamp = _now_ms()
        entries = [Metric(key, value, timestamp, step) for key, value in fresh.items()]
        for batch in _batches(entries, MAX_METRICS_PER_BATCH):
            self.client.log_batch(run_id, metrics=batch)
        self._last_step.update(dict.fromkeys(fresh, step))
        return fresh

    def register_model(self, model_uri: str, name: str, tags: Mapping[str, Any]) -> str:
        """Register a logged model as a new version of ``name`` in the Model Registry (created
        if needed), with ``tags`` on the version; returns the version number."""
        import mlflow

        mlflow.set_tracking_uri(self.uri)
        version = mlflow.register_model(
            model_uri, name, tags={key: str(value) for key, value in tags.items()}
        )
        return str(version.version)

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        """Copy a local file or folder into the run's artifacts."""
        self.client.log_artifact(self._run(), str(path), artifact_path=artifact_path)

    def log_artifacts(self, folder: str | Path, artifact_path: str | None = None) -> None:
        """Copy the contents of a local folder into the run's artifacts, under ``artifact_path``."""
        self.client.log_artifacts(self._run(), str(folder), artifact_path=artifact_path)

    def log_image(self, image: Any, key: str, step: int) -> None:
        """An (H, W, 3) uint8 image under ``key`` at ``step`` (the UI's image slider)."""
        self.client.log_image(self._run(), image, key=_component(key), step=step)

    def log_pytorch_model(
        self, module: Any, name: str, input_example: tuple[Any, ...], requirements: list[str]
    ) -> str:
        """Log ``module`` as an mlflow pytorch model (``torch.export`` program); returns its URI.

        ``input_example`` (numpy arrays with a batch of at least 2, so the batch dimension
        stays dynamic) is required by the pt2 format (docs/ecosystem.md #28) and stored with the
        model. ``requirements`` are pinned explicitly: torch's local ``+cpu`` label would
        otherwise produce an unresolvable requirement.
        """
        import mlflow
        import mlflow.pytorch
        from mlflow.models.signature import ModelSignature
        from mlflow.types.schema import Schema, TensorSpec

        # A tuple example is not inferred into a signature; pt2 needs one of TensorSpecs.
        # Batch -1: dynamic (the rest of each shape is fixed by the export).
        signature = ModelSignature(
            inputs=Schema(
                [
                    TensorSpec(example.dtype, (-1, *example.shape[1:]), name=f"input_{index}")
                    for index, example in enumerate(input_example)
                ]
            )
        )
        mlflow.set_tracking_uri(self.uri)
        # log_model writes to the fluent "active run". Leaving the block marks the run
        # FINISHED (FAILED on an exception), so call this last; end() sets the final status.
        with mlflow.start_run(run_id=self._run()):
            info = mlflow.pytorch.log_model(
                module,
                name=name,
                input_example=input_example,
                signature=signature,
                serialization_format="pt2",
                pip_requirements=requirements,
            )
        return info.model_uri

    def run_url(self) -> str:
        """Where the run is in the dashboard (relative to its address for sqlite stores)."""
        run = self.client.get_run(self._run())
        base = (
            self.uri
            if urlparse(self.uri).scheme in HTTP_SCHEMES
            else (f"http://{DASHBOARD_HOST}:{DASHBOARD_PORT}")
        )
        return f"{base.rstrip('/')}/#/experiments/{run.info.experiment_id}/runs/{run.info.run_id}"

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        """Set tags (values as strings, cut to mlflow's length limit)."""
        run_id = self._run()
        entries = [RunTag(key, str(value)[:MAX_TAG_VALUE_CHARS]) for key, value in tags.items()]
        for batch in _batches(entries, MAX_PARAMS_TAGS_PER_BATCH):
            self.client.log_batch(run_id, tags=batch)

    def log_dataset(
        self, source_uri: str, name: str, digest: str, context: str = INGEST_CONTEXT
    ) -> None:
        """Record a dataset input (metadata only: where it is and its digest).

        ``context`` is what the run did with it (``ingest`` wrote it, ``train`` read it).
        """
        with warnings.catch_warnings():
            # Two registered sources both claim local paths; mlflow warns and picks one.
            warnings.simplefilter("ignore", UserWarning)
            source = resolve_dataset_source(source_uri)
        dataset = MetaDataset(source, name=name, digest=digest[:MAX_DATASET_DIGEST_CHARS])
        entry = DatasetInput(
            dataset=dataset._to_mlflow_entity(),
            tags=[InputTag(key=DATASET_CONTEXT_TAG, value=context)],
        )
        self.client.log_inputs(self._run(), datasets=[entry])

    def end(self, status: str = RUN_FINISHED) -> None:
        """Close the run with ``status`` (FINISHED, FAILED or KILLED)."""
        self.client.set_terminated(self._run(), status=status)
        self.run_id = None


def run_exists(uri: str, run_id: str) -> bool:
    """Whether the store has a run with this id (deleted runs count as absent)."""
    try:
        run = MlflowClient(tracking_uri=uri).get_run(run_id)
    except MlflowException:
        return False
    return run.info.lifecycle_stage != "deleted"


def set_run_tags(uri: str, run_id: str, tags: Mapping[str, Any]) -> None:
    """Tag another run (e.g. a pre-train with the fine-tune that started from it)."""
    client = MlflowClient(tracking_uri=uri)
    for key, value in tags.items():
        client.set_tag(run_id, key, str(value)[:MAX_TAG_VALUE_CHARS])


def find_ingest_run(uri: str, digest: str, experiment: str = "ingest") -> str | None:
    """The newest run of ``experiment`` that logged the dataset with this digest, if any."""
    client = MlflowClient(tracking_uri=uri)
    found = client.get_experiment_by_name(experiment)
    if found is None:
        return None
    runs = client.search_runs(
        [found.experiment_id],
        filter_string=f"tags.dataset_digest = '{digest}'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return runs[0].info.run_id if runs else None


def describe_run(uri: str, run_id: str) -> dict[str, str]:
    """Experiment id and name, run name and tags of a run (for lineage).

    Raises:
        ValueError: no such run in the store.
    """
    client = MlflowClient(tracking_uri=uri)
    try:
        run = client.get_run(run_id)
    except MlflowException:
        raise ValueError(f"no mlflow run {run_id!r} in {uri}") from None
    experiment = client.get_experiment(run.info.experiment_id)
    return {
        "run_id": run_id,
        "run_name": run.info.run_name or "",
        "experiment_id": run.info.experiment_id,
        "experiment_name": experiment.name,
        **{f"tag.{key}": value for key, value in run.data.tags.items()},
    }


def download_run_artifacts(uri: str, run_id: str, artifact_path: str, dst: str | Path) -> Path:
    """Copy ``artifact_path`` of a run into local folder ``dst``; returns the local path.

    Raises:
        ValueError: the run has no such artifact.
    """
    client = MlflowClient(tracking_uri=uri)
    if not client.list_artifacts(run_id, artifact_path):
        raise ValueError(f"mlflow run {run_id} has no artifact {artifact_path!r}")
    Path(dst).mkdir(parents=True, exist_ok=True)
    return Path(client.download_artifacts(run_id, artifact_path, dst_path=str(dst)))


class NullTracker:
    """:class:`Tracker`'s methods doing nothing, for ``--no-mlflow``."""

    run_id: str | None = None

    def start_system_metrics(
        self, node: str | None = None, interval_s: float = SYSTEM_METRICS_INTERVAL_S
    ) -> None:
        return None

    def stop_system_metrics(self) -> None:
        return None

    def start(
        self, experiment: str, run_name: str | None = None, tags: Mapping[str, Any] | None = None
    ) -> None:
        return None

    def resume(self, run_id: str) -> None:
        return None

    def log_params(self, params: Mapping[str, Any]) -> None:
        return None

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> dict[str, float]:
        return {}

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        return None

    def log_artifacts(self, folder: str | Path, artifact_path: str | None = None) -> None:
        return None

    def log_image(self, image: Any, key: str, step: int) -> None:
        return None

    def log_pytorch_model(
        self, module: Any, name: str, input_example: tuple[Any, ...], requirements: list[str]
    ) -> str:
        return ""

    def register_model(self, model_uri: str, name: str, tags: Mapping[str, Any]) -> str:
        return ""

    def run_url(self) -> str:
        return ""

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        return None

    def log_dataset(
        self, source_uri: str, name: str, digest: str, context: str = INGEST_CONTEXT
    ) -> None:
        return None

    def end(self, status: str = RUN_FINISHED) -> None:
        return None
