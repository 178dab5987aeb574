# `mlflow db upgrade` once, before the server starts: it creates the schema in an empty database
# or migrates it after an mlflow upgrade. The server itself refuses an out-of-date schema
# ("Detected out-of-date database schema"), and several processes initialising one fresh
# database at once fail (docs/ecosystem.md #26), so the schema is never left to the server pods.
#
# Jobs are immutable: to run it again (a new mlflow version), delete it first:
#   kubectl -n mlops delete job mlflow-db-upgrade --ignore-not-found
#   kubectl apply -f infra/mlflow/k8s/db-upgrade-job.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: mlflow-db-upgrade
  namespace: mlops
  labels:
    app.kubernetes.io/name: mlflow
    app.kubernetes.io/component: db-upgrade
spec:
  backoffLimit: 3
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mlflow
        app.kubernetes.io/component: db-upgrade
    spec:
      restartPolicy: Never
      containers:
        - name: db-upgrade
          image: ghcr.io/mlflow/mlflow:v3.18.0-full # = the mlflow pin of pyproject.toml
          command: ["mlflow", "db", "upgrade"]
          # The URI is positional; Kubernetes expands $(VAR) from the env below, so the
          # password stays in the Secret.
          args: ["$(MLFLOW_BACKEND_STORE_URI)"]
          env:
            - name: MLFLOW_BACKEND_STORE_URI
              valueFrom:
                secretKeyRef: {name: mlflow-db, key: backend-store-uri}
          resources:
            requests: {cpu: 250m, memory: 512Mi}
            limits: {memory: 1Gi}
