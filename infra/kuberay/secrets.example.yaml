# Example Secrets for the Ray pods. Copy, fill in, apply, and never commit the filled-in copy:
#
#   cp infra/kuberay/secrets.example.yaml /somewhere/private/secrets.yaml   # edit the values
#   kubectl apply -f /somewhere/private/secrets.yaml
#
# or create them without a file:
#
#   kubectl -n twostream create secret generic twostream-s3 \
#       --from-literal=AWS_ACCESS_KEY_ID=... --from-literal=AWS_SECRET_ACCESS_KEY=...
#
# The Ray manifests read these keys with secretKeyRef and `optional: true`: a missing key leaves
# the variable unset (e.g. no AWS_ENDPOINT_URL on AWS itself; no keys at all with IRSA / pod
# identity). Ray pods need S3 credentials only for shards in s3:// (jobs/ingest.py --out,
# the training jobs' --shards); mlflow artifacts go through the tracking server
# (--artifacts-destination), which has its own credentials (infra/mlflow/k8s/secret.example.yaml).
#
# Ray's own token needs no Secret here: with `authOptions: {mode: token}` KubeRay (>= 1.5.1)
# generates one per cluster and injects RAY_AUTH_MODE and RAY_AUTH_TOKEN into every Ray
# container (infra/README.md says how to read it for `ray job submit`).
apiVersion: v1
kind: Secret
metadata:
  name: twostream-s3
  namespace: twostream
type: Opaque
stringData:
  AWS_ACCESS_KEY_ID: CHANGE_ME
  AWS_SECRET_ACCESS_KEY: CHANGE_ME
  # S3-compatible stores (MinIO, Ceph RGW...) only; delete the key on AWS. pyarrow.fs, which
  # reads and writes the s3:// shards, reads AWS_ENDPOINT_URL.
  AWS_ENDPOINT_URL: https://CHANGE_ME.example.internal:9000
  AWS_DEFAULT_REGION: CHANGE_ME
