# An mlflow 3.18.0 tracking server for a cluster on VMs or your own machines: Postgres for runs
# and metrics, artifacts in S3 (or any S3-compatible store) through the server, and the schema
# migrated once by `mlflow db upgrade` before the server starts (docs/ecosystem.md #26: a fresh
# database migrated by several processes at once fails).
#
#   cd infra/mlflow && cp .env.example .env      # fill in; .env holds passwords: never commit it
#   docker compose up -d
#   docker compose logs -f mlflow                # /health answers after about 20 s
#                                                # (docs/ecosystem.md #30)
#
# Clients: MLFLOW_TRACKING_URI=http://<this host>:5000. They upload artifacts to the server
# (experiments get mlflow-artifacts:/ locations), so only the server needs S3 credentials.
name: twostream-mlflow

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-mlflow}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in infra/mlflow/.env}
      POSTGRES_DB: ${POSTGRES_DB:-mlflow}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U $${POSTGRES_USER} -d $${POSTGRES_DB}"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  # Creates the schema on an empty database, or migrates it after an mlflow upgrade; exits 0.
  mlflow-db-upgrade:
    image: ghcr.io/mlflow/mlflow:v3.18.0-full # the -full image has psycopg2 and boto3
    depends_on:
      postgres:
        condition: service_healthy
    environment:
      # The driver is named: SQLAlchemy 2.1 (what mlflow 3.18 installs) reads a bare
      # postgresql:// as psycopg 3, which the -full image does not have.
      MLFLOW_BACKEND_STORE_URI: postgresql+psycopg2://${POSTGRES_USER:-mlflow}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/${POSTGRES_DB:-mlflow}
    # The URI is a positional argument of `mlflow db upgrade`; the shell reads it from the
    # environment ($$ is a literal $ for compose).
    command: ["sh", "-c", "mlflow db upgrade \"$${MLFLOW_BACKEND_STORE_URI}\""]
    restart: "no"

  mlflow:
    image: ghcr.io/mlflow/mlflow:v3.18.0-full
    depends_on:
      mlflow-db-upgrade:
        condition: service_completed_successfully
    # AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_DEFAULT_REGION and, for S3-compatible
    # stores, MLFLOW_S3_ENDPOINT_URL: from .env, and only those set there (an empty endpoint
    # variable would break the S3 client). None at all with an instance profile.
    env_file:
      - .env
    command:
      - mlflow
      - server
      - --backend-store-uri
      - postgresql+psycopg2://${POSTGRES_USER:-mlflow}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/${POSTGRES_DB:-mlflow}
      - --artifacts-destination
      - s3://${MLFLOW_S3_BUCKET:?set MLFLOW_S3_BUCKET}/mlflow-artifacts
      # 0.0.0.0 inside the container, so the published port reaches it; which Host headers the
      # server answers is --allowed-hosts (mlflow's default is localhost and private IPs only).
      - --host
      - 0.0.0.0
      - --port
      - "5000"
      - --allowed-hosts
      - ${MLFLOW_ALLOWED_HOSTS:-localhost:*,127.0.0.1:*}
      - --workers
      - "4"
    ports:
      # Loopback by default; MLFLOW_PUBLISH=0.0.0.0 in .env for the Ray nodes to reach it (and
      # their Host header, e.g. 10.0.0.10:5000, in MLFLOW_ALLOWED_HOSTS).
      - ${MLFLOW_PUBLISH:-127.0.0.1}:5000:5000
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:5000/health')"]
      interval: 10s
      timeout: 5s
      retries: 30
    restart: unless-stopped

volumes:
  pgdata:
