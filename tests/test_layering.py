"""Import rules between the packages, checked on the source with ast (no imports run).

Why: ``models/`` and ``ingest/`` import no Ray, no mlflow, not each other and nothing above them
(``ingest/`` not even torch), so their tests start in milliseconds without a cluster and the
networks can be reused on their own, in a notebook say. Ray Train and mlflow each have a single
home module in ``pipeline/``, and nothing imports ``jobs/``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> top-level modules it must never import
FORBIDDEN = {
    "models": {
        "ray",
        "mlflow",
        "webdataset",
        "pyarrow",
        "cv2",
        "PIL",
        "pipeline",
        "ingest",
        "jobs",
    },
    "ingest": {"torch", "ray", "mlflow", "models", "pipeline", "jobs"},
    "pipeline": {"jobs"},
}
# Within pipeline, these libraries each have one home module.
SINGLE_HOME = {"ray.train": "pipeline/train_loop.py", "mlflow": "pipeline/tracking.py"}


def imported_modules(path: Path) -> set[str]:
    """Every absolute module name imported by a file (``import a.b`` and ``from a.b import c``)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def python_files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_import_rules(package: str) -> None:
    files = python_files(package)
    assert files, f"{package}/ has no Python files"
    violations = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in files
        for name in sorted(imported_modules(path))
        if name.split(".")[0] in FORBIDDEN[package]
    ]
    assert not violations, "\n".join(violations)


# The training library reads data only through the shard schema (and the shipped KITTI ground
# truth); only the modules that run a whole job over a data source (ingest, evaluation of a
# model on a source, inference on footage, the benchmarks) use ingest's sources and runners.
INGEST_FOR_ALL = ("ingest.schema", "ingest.kitti_gt")
JOB_MODULES = (
    "pipeline/ingest_job.py",
    "pipeline/model_evaluation.py",
    "pipeline/infer_job.py",
    "pipeline/benchmarks/",
)


def test_the_training_library_uses_only_the_ingest_schema() -> None:
    violations = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in python_files("pipeline")
        if not str(path.relative_to(ROOT)).startswith(JOB_MODULES)
        for name in imported_modules(path)
        if name.split(".")[0] == "ingest" and not name.startswith(INGEST_FOR_ALL)
    ]
    assert not violations, "\n".join(violations)


@pytest.mark.parametrize(("module", "home"), sorted(SINGLE_HOME.items()))
def test_library_has_a_single_home_in_pipeline(module: str, home: str) -> None:
    offenders = [
        str(path.relative_to(ROOT))
        for path in python_files("pipeline")
        if str(path.relative_to(ROOT)) != home
        and any(name == module or name.startswith(module + ".") for name in imported_modules(path))
    ]
    assert not offenders, f"{module} may only be imported in {home}: {offenders}"


def test_nothing_imports_jobs() -> None:
    packages = ("models", "ingest", "pipeline")
    offenders = [
        str(path.relative_to(ROOT))
        for package in packages
        for path in python_files(package)
        if any(name.split(".")[0] == "jobs" for name in imported_modules(path))
    ]
    assert not offenders


def test_rules_detect_a_violation(tmp_path: Path) -> None:
    # The checker itself must see both import forms, or the rules above prove nothing.
    sample = tmp_path / "sample.py"
    sample.write_text("import torch.nn as nn\nfrom ray.train import report\n")
    assert {"torch.nn", "ray.train", "ray.train.report"} <= imported_modules(sample)
