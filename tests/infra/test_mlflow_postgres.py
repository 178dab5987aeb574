"""infra/mlflow/docker-compose.yaml's own commands, run for real without Docker: a Postgres
server (Debian's PostgreSQL, password auth, on 127.0.0.1) and the local S3-compatible store
stand in for the compose file's ``postgres`` service and for S3.

The compose file's ``mlflow db upgrade`` command creates the schema, and the Kubernetes
upgrade Job's command, run after it, leaves the schema as it is. Then the compose file's
``mlflow server`` command, with the values of ``.env.example`` filled in, serves a run whose
artifact lands in the bucket, and the run is in Postgres. Only what a machine without Docker
must change is changed: the ``postgres`` host becomes 127.0.0.1 and a free port, and the
server binds 127.0.0.1 with one worker. Everything is checked through each server's own API.

PostgreSQL comes with this machine kind's image (``.ci/run`` installs it where it is missing).
Without it the test skips, unless ``TWOSTREAM_REQUIRE_POSTGRES`` is set (CI), where it fails.
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

import boto3
import psycopg2
import pytest
import yaml
from helpers import free_port, run_local_script
from mlflow.tracking import MlflowClient

from infra.local import service

pytestmark = [pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
MLFLOW_INFRA = REPO / "infra" / "mlflow"
VENV_BIN = Path(sys.executable).parent
POSTGRES_USER = "postgres"  # who runs the server when the tests run as root (initdb refuses)
# ${NAME}, ${NAME:-default} and ${NAME:?error}: the interpolation compose applies.
# $(NAME): how Kubernetes expands a container's env into its command and args.
KUBE_VARIABLE = re.compile(r"\$\((?P<name>\w+)\)")
COMPOSE_VARIABLE = re.compile(r"\$\{(?P<name>\w+)(?::(?P<op>[-?])(?P<arg>[^}]*))?\}")


def _interpolate(text: str, values: Mapping[str, str]) -> str:
    """``text`` as compose hands it to the container: variables filled in, ``$$`` a ``$``."""

    def fill(match: re.Match) -> str:
        name, op, arg = match["name"], match["op"], match["arg"]
        if values.get(name):
            return values[name]
        if op == "-":
            return arg
        raise AssertionError(f"compose would refuse to start: {name} unset ({arg})")

    parts = text.split("$$")
    return "$".join(COMPOSE_VARIABLE.sub(fill, part) for part in parts)


def _env_example(**filled: str) -> dict[str, str]:
    """``.env.example``'s settings, placeholders replaced by ``filled``, commented-out lines
    named in ``filled`` switched on."""
    values = {}
    for line in (MLFLOW_INFRA / ".env.example").read_text().splitlines():
        line = line.strip()
        setting = line.removeprefix("#").strip()
        if "=" not in setting or " " in setting.split("=", 1)[0]:
            continue
        name, value = setting.split("=", 1)
        if line.startswith("#") and name not in filled:
            continue
        values[name] = filled.get(name, value)
    assert "CHANGE_ME" not in values.values(), values
    return values


def _postgres_bin() -> Path | None:
    found = shutil.which("initdb")
    if found:
        return Path(found).resolve().parent
    versions = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return Path(versions[-1]).parent if versions else None


def _require_postgres() -> Path:
    bin_dir = _postgres_bin()
    if bin_dir is not None:
        return bin_dir
    message = "PostgreSQL's server is not installed (apt-get install postgresql)"
    if os.environ.get("TWOSTREAM_REQUIRE_POSTGRES"):
        pytest.fail(message)
    pytest.skip(message)


def _as_owner(command: list[str]) -> list[str]:
    """``command`` as the user that may run Postgres: initdb and postgres refuse root."""
    if os.geteuid() != 0:
        return command
    return ["runuser", "-u", POSTGRES_USER, "--", *command]


@contextlib.contextmanager
def _postgres(user: str, password: str, database: str) -> Iterator[int]:
    """A fresh Postgres cluster with password (scram) auth on 127.0.0.1; yields its port."""
    bin_dir = _require_postgres()
    # Under /tmp, not pytest's tmp_path: root's pytest folders are closed to the postgres user.
    root = Path(tempfile.mkdtemp(prefix="twostream-pg-"))
    port = free_port()
    data = root / "data"

    def run(*command: str, env: dict[str, str] | None = None) -> None:
        result = subprocess.run(_as_owner(list(command)), capture_output=True, text=True,
                                timeout=120, check=False, env=env)  # fmt: skip
        assert result.returncode == 0, f"{command[0]}: {result.stdout}{result.stderr}"

    started = False
    try:
        password_file = root / "password"
        password_file.write_text(password)
        if os.geteuid() == 0:
            for path in (root, password_file):
                shutil.chown(path, pwd.getpwnam(POSTGRES_USER).pw_uid)
        run(str(bin_dir / "initdb"), "-D", str(data), "-U", user, "--pwfile", str(password_file),
            "-A", "scram-sha-256", "-E", "UTF8")  # fmt: skip
        run(str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(root / "server.log"), "-w",
            "-o", f"-p {port} -k {root} -c listen_addresses=127.0.0.1", "start")  # fmt: skip
        started = True
        run(str(bin_dir / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", user, database,
            env={**os.environ, "PGPASSWORD": password})  # fmt: skip
        yield port
    finally:
        if started:
            run(str(bin_dir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop")
        shutil.rmtree(root, ignore_errors=True)


def _mlflow_env(values: Mapping[str, str]) -> dict[str, str]:
    """This environment with the venv's mlflow first on PATH, without its own AWS_ and
    MLFLOW_ settings, and ``values`` (the .env) on top. (``service.start`` lays it over this
    process's environment, so for the server the removal holds only where the suite sets
    none of those, as it does not.)"""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("AWS_", "MLFLOW_"))}  # fmt: skip
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    return env | dict(values)


def _kubernetes_upgrade(store_uri: str) -> list[str]:
    """The command of k8s/db-upgrade-job.yaml's container, its ``$(VAR)`` references expanded
    as Kubernetes does, with ``store_uri`` as the Secret's backend-store-uri."""
    job = yaml.safe_load((MLFLOW_INFRA / "k8s" / "db-upgrade-job.yaml").read_text())
    (container,) = job["spec"]["template"]["spec"]["containers"]
    env = {"MLFLOW_BACKEND_STORE_URI": store_uri}
    references = {e["name"] for e in container["env"]}
    assert references == set(env), references
    argv = [*container["command"], *container.get("args", [])]
    return [KUBE_VARIABLE.sub(lambda m: env[m["name"]], part) for part in argv]


def test_the_upgrade_and_server_commands_work_on_postgres_and_s3(
    tmp_path: Path,
) -> None:
    compose = yaml.safe_load((MLFLOW_INFRA / "docker-compose.yaml").read_text())
    services = compose["services"]
    password = "pw-" + os.urandom(6).hex()
    bucket = "twostream-mlflow"
    s3_state = tmp_path / "s3"
    s3_port = free_port()
    run_local_script(
        "s3_server.py",
        "start",
        "--port",
        str(s3_port),
        "--state-dir",
        str(s3_state),
        "--bucket",
        bucket,
    )
    try:
        endpoint = f"http://127.0.0.1:{s3_port}"
        values = _env_example(
            POSTGRES_PASSWORD=password,
            MLFLOW_S3_BUCKET=bucket,
            AWS_ACCESS_KEY_ID="local-test",
            AWS_SECRET_ACCESS_KEY="local-test-secret",
            MLFLOW_S3_ENDPOINT_URL=endpoint,
        )
        with _postgres(values["POSTGRES_USER"], password, values["POSTGRES_DB"]) as pg_port:
            here = f"@127.0.0.1:{pg_port}/"

            def local(text: str) -> str:
                filled = _interpolate(text, values)
                return filled.replace("@postgres:5432/", here)

            # The schema, by the upgrade service's command; then the Kubernetes Job's command
            # (the migration after an mlflow upgrade) finds it current and changes nothing.
            upgrade = services["mlflow-db-upgrade"]
            upgrade_env = {k: local(v) for k, v in upgrade["environment"].items()}
            store_uri = upgrade_env["MLFLOW_BACKEND_STORE_URI"]
            assert here in store_uri and password in store_uri
            compose_upgrade = [local(part) for part in upgrade["command"]]
            for command in (compose_upgrade, _kubernetes_upgrade(store_uri)):
                result = subprocess.run(command, env=_mlflow_env(values) | upgrade_env,
                                        capture_output=True, text=True, timeout=300,
                                        check=False)  # fmt: skip
                assert result.returncode == 0, result.stdout + result.stderr[-3000:]

            # The server, by the mlflow service's command: loopback, a free port, one worker.
            argv = [local(part) for part in services["mlflow"]["command"]]
            assert argv[argv.index("--backend-store-uri") + 1] == store_uri
            port = free_port()
            for flag, value in (("--host", "127.0.0.1"), ("--port", str(port)), ("--workers", "1")):
                argv[argv.index(flag) + 1] = value
            argv[0] = str(VENV_BIN / argv[0])
            base = f"http://127.0.0.1:{port}"
            server_state = tmp_path / "mlflow"
            service.start(server_state, "mlflow-postgres", argv, marker=["mlflow", "server"],
                          info={}, healthy=lambda _: service.http_ok(base + "/health"),
                          timeout_s=240, group=True, env=_mlflow_env(values))  # fmt: skip
            try:
                client = MlflowClient(base)
                experiment = client.create_experiment("compose-check")
                run = client.create_run(experiment)
                run_id = run.info.run_id
                client.log_param(run_id, "preset", "paper")
                client.log_metric(run_id, "loss", 0.25, step=3)
                note = tmp_path / "note.txt"
                note.write_text("artifact through the server to S3\n")
                client.log_artifact(run_id, str(note))
                client.set_terminated(run_id)

                # Through mlflow's API.
                fetched = client.get_run(run_id)
                assert fetched.data.params == {"preset": "paper"}
                assert [(m.step, m.value) for m in client.get_metric_history(run_id, "loss")] == [
                    (3, 0.25)
                ]
                assert [a.path for a in client.list_artifacts(run_id)] == ["note.txt"]
                assert client.get_experiment(experiment).artifact_location.startswith(
                    "mlflow-artifacts:"
                )
            finally:
                service.stop(
                    server_state, "mlflow-postgres", marker=["mlflow", "server"], group=True
                )

            # The run is in Postgres, at the schema's head revision.
            dsn = store_uri.replace("+psycopg2", "")
            with contextlib.closing(psycopg2.connect(dsn)) as db, db.cursor() as cursor:
                cursor.execute("SELECT status FROM runs WHERE run_uuid = %s", (run_id,))
                assert cursor.fetchall() == [("FINISHED",)]
                cursor.execute("SELECT version_num FROM alembic_version")
                assert len(cursor.fetchall()) == 1

        # The artifact is in the bucket, under the compose file's prefix.
        s3 = boto3.client(
            "s3",
            endpoint_url=endpoint,
            aws_access_key_id=values["AWS_ACCESS_KEY_ID"],
            aws_secret_access_key=values["AWS_SECRET_ACCESS_KEY"],
            region_name=values["AWS_DEFAULT_REGION"],
        )
        keys = [o["Key"] for o in s3.list_objects_v2(Bucket=bucket).get("Contents", [])]
        assert any(k.startswith("mlflow-artifacts/") and k.endswith(f"{run_id}/artifacts/note.txt")
                   for k in keys), keys  # fmt: skip
    finally:
        run_local_script("s3_server.py", "stop", "--state-dir", str(s3_state))
