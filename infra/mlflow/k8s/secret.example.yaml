# Example Secrets of the mlflow server. Copy, fill in, apply; never commit the filled-in copy.
#
# The Postgres database is yours (a managed one such as RDS / Cloud SQL, or an operator's):
# these manifests only connect to it. The password sits inside a URI: URL-safe characters only,
# or percent-encode the others.
apiVersion: v1
kind: Secret
metadata:
  name: mlflow-db
  namespace: mlops
type: Opaque
stringData:
  backend-store-uri: postgresql+psycopg2://mlflow:CHANGE_ME@CHANGE_ME.postgres.example.internal:5432/mlflow
---
# S3 credentials of the server (artifacts are proxied through it: --artifacts-destination).
# Delete the access keys when the pod gets S3 access from IRSA / workload identity; keep
# MLFLOW_S3_ENDPOINT_URL only for S3-compatible stores (MinIO, Ceph RGW...).
apiVersion: v1
kind: Secret
metadata:
  name: mlflow-s3
  namespace: mlops
type: Opaque
stringData:
  AWS_ACCESS_KEY_ID: CHANGE_ME
  AWS_SECRET_ACCESS_KEY: CHANGE_ME
  AWS_DEFAULT_REGION: CHANGE_ME
  MLFLOW_S3_ENDPOINT_URL: https://CHANGE_ME.example.internal:9000
