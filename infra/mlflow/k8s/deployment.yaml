# The mlflow 3.18.0 tracking server: runs, metrics and the model registry in Postgres (Secret
# mlflow-db), artifacts in S3 through the server (--artifacts-destination; clients upload over
# HTTP and need no S3 credentials). Apply after job/mlflow-db-upgrade has completed
# (namespace.yaml lists the order): on an out-of-date schema the server exits, and the pod
# restarts until the Job has run.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: mlflow
  namespace: mlops
  labels:
    app.kubernetes.io/name: mlflow
    app.kubernetes.io/component: server
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: mlflow
      app.kubernetes.io/component: server
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mlflow
        app.kubernetes.io/component: server
    spec:
      containers:
        - name: mlflow
          image: ghcr.io/mlflow/mlflow:v3.18.0-full # = the mlflow pin; -full has psycopg2, boto3
          command: ["mlflow", "server"]
          args:
            - --backend-store-uri
            - $(MLFLOW_BACKEND_STORE_URI) # expanded by Kubernetes from the Secret below
            - --artifacts-destination
            - s3://YOUR_BUCKET/mlflow-artifacts # fill in
            # Bind all interfaces inside the pod; --allowed-hosts decides which Host headers
            # are answered (mlflow's default, localhost and private IPs, has no Service names).
            - --host
            - 0.0.0.0
            - --port
            - "5000"
            - --allowed-hosts
            - mlflow.mlops.svc.cluster.local:*,mlflow.mlops.svc:*,mlflow.mlops:*,mlflow:*,localhost:*,127.0.0.1:*
            - --workers
            - "4"
          env:
            - name: MLFLOW_BACKEND_STORE_URI
              valueFrom:
                secretKeyRef: {name: mlflow-db, key: backend-store-uri}
            - name: AWS_ACCESS_KEY_ID
              valueFrom:
                secretKeyRef: {name: mlflow-s3, key: AWS_ACCESS_KEY_ID, optional: true}
            - name: AWS_SECRET_ACCESS_KEY
              valueFrom:
                secretKeyRef: {name: mlflow-s3, key: AWS_SECRET_ACCESS_KEY, optional: true}
            - name: AWS_DEFAULT_REGION
              valueFrom:
                secretKeyRef: {name: mlflow-s3, key: AWS_DEFAULT_REGION, optional: true}
            - name: MLFLOW_S3_ENDPOINT_URL
              valueFrom:
                secretKeyRef: {name: mlflow-s3, key: MLFLOW_S3_ENDPOINT_URL, optional: true}
          ports:
            - name: http
              containerPort: 5000
          # /health is exempt from the Host check. The server takes about 20 s to answer
          # (docs/ecosystem.md #30).
          startupProbe:
            httpGet: {path: /health, port: http}
            periodSeconds: 5
            failureThreshold: 36
          readinessProbe:
            httpGet: {path: /health, port: http}
            periodSeconds: 10
          livenessProbe:
            httpGet: {path: /health, port: http}
            periodSeconds: 20
            failureThreshold: 6
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {memory: 4Gi}
