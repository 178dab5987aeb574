# A long-lived RayCluster for development and ad-hoc jobs (`ray job submit` from a laptop through
# a port-forward, see infra/README.md). The RayJob manifests beside this file each bring up their
# own cluster of the same shape and delete it when the job ends.
#
#   kubectl apply -f infra/kuberay/storage.yaml          # namespace twostream + the /data volume
#   kubectl apply -f /somewhere/private/secrets.yaml     # from secrets.example.yaml
#   kubectl apply -f infra/kuberay/raycluster.yaml
#
# Needs KubeRay >= 1.5.1 (spec.authOptions) and the images of infra/docker.
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: twostream-dev
  namespace: twostream
  labels:
    app.kubernetes.io/part-of: twostream
spec:
  rayVersion: "2.61.0" # must match the images' Ray (pyproject.toml pins ray==2.61.0)
  # Ray 2.61 turns token auth on by default (docs/ecosystem.md #19). With authOptions KubeRay
  # generates a Secret holding the token (named after the cluster, key auth_token) and sets
  # RAY_AUTH_MODE and RAY_AUTH_TOKEN in every Ray container. KubeRay >= 1.6 also takes
  # `secretName: <your Secret>` here (in the v1.6.2 API reference), for a token that outlives
  # the cluster.
  authOptions:
    mode: token
  headGroupSpec:
    rayStartParams:
      num-cpus: "0" # no training workers or ingest tasks on the head; the job drivers run here
      dashboard-host: "0.0.0.0" # reached through the head Service; the token guards it
    template:
      spec:
        containers:
          - name: ray-head
            image: ghcr.io/YOUR_ORG/twostream:0.1.0-cuda # fill in: your registry (infra/docker)
            workingDir: /home/ray/twostream # job entrypoints are `python jobs/NAME.py`
            ports:
              - containerPort: 6379
                name: gcs-server
              - containerPort: 8265
                name: dashboard
              - containerPort: 10001
                name: client
            env:
              # The tracking server of infra/mlflow/k8s (Service mlflow, namespace mlops).
              - name: MLFLOW_TRACKING_URI
                value: http://mlflow.mlops.svc.cluster.local:5000
              # Optional S3 access, for shards in s3:// (secrets.example.yaml).
              - name: AWS_ACCESS_KEY_ID
                valueFrom:
                  secretKeyRef: {name: twostream-s3, key: AWS_ACCESS_KEY_ID, optional: true}
              - name: AWS_SECRET_ACCESS_KEY
                valueFrom:
                  secretKeyRef: {name: twostream-s3, key: AWS_SECRET_ACCESS_KEY, optional: true}
              - name: AWS_ENDPOINT_URL
                valueFrom:
                  secretKeyRef: {name: twostream-s3, key: AWS_ENDPOINT_URL, optional: true}
              - name: AWS_DEFAULT_REGION
                valueFrom:
                  secretKeyRef: {name: twostream-s3, key: AWS_DEFAULT_REGION, optional: true}
            resources:
              requests: {cpu: "4", memory: 16Gi}
              limits: {cpu: "4", memory: 16Gi}
            volumeMounts:
              - {name: dshm, mountPath: /dev/shm}
              - {name: data, mountPath: /data} # drivers read summary.json, write run state
        volumes:
          # Ray's object store lives in /dev/shm (30 % of the pod's memory by default); a
          # container's default 64 MiB makes Ray spill to /tmp (docs/ecosystem.md #23).
          # Memory-backed emptyDir usage counts against the container's memory limit.
          - name: dshm
            emptyDir: {medium: Memory, sizeLimit: 8Gi}
          - name: data
            persistentVolumeClaim: {claimName: twostream-data}
  workerGroupSpecs:
    # GPU workers: 2 pods x 4 GPUs = the 8 DDP ranks of the training jobs. KubeRay derives Ray's
    # CPU/GPU/memory resources from the limits: 32 CPUs per pod = 4 ranks x --cpus-per-worker 8.
    - groupName: gpu
      replicas: 2
      minReplicas: 2
      maxReplicas: 2
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-worker
              image: ghcr.io/YOUR_ORG/twostream:0.1.0-cuda # fill in: your registry
              workingDir: /home/ray/twostream
              env:
                # The tracking server of infra/mlflow/k8s (Service mlflow, namespace mlops).
                - name: MLFLOW_TRACKING_URI
                  value: http://mlflow.mlops.svc.cluster.local:5000
                # Optional S3 access, for shards in s3:// (secrets.example.yaml).
                - name: AWS_ACCESS_KEY_ID
                  valueFrom:
                    secretKeyRef: {name: twostream-s3, key: AWS_ACCESS_KEY_ID, optional: true}
                - name: AWS_SECRET_ACCESS_KEY
                  valueFrom:
                    secretKeyRef: {name: twostream-s3, key: AWS_SECRET_ACCESS_KEY, optional: true}
                - name: AWS_ENDPOINT_URL
                  valueFrom:
                    secretKeyRef: {name: twostream-s3, key: AWS_ENDPOINT_URL, optional: true}
                - name: AWS_DEFAULT_REGION
                  valueFrom:
                    secretKeyRef: {name: twostream-s3, key: AWS_DEFAULT_REGION, optional: true}
              resources:
                requests: {cpu: "32", memory: 200Gi, nvidia.com/gpu: 4}
                limits: {cpu: "32", memory: 200Gi, nvidia.com/gpu: 4}
              volumeMounts:
                - {name: dshm, mountPath: /dev/shm}
                - {name: data, mountPath: /data}
          tolerations:
            - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
          volumes:
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 64Gi}
            - name: data
              persistentVolumeClaim: {claimName: twostream-data}
    # CPU workers for ingest: one Ray task (1 CPU) per session, and a task holds its whole
    # session in memory (ingest/session.py), so memory per pod >= CPUs x the largest session's
    # JPEG bytes (about 1.5x that with --resize). See infra/README.md.
    - groupName: cpu
      replicas: 1
      minReplicas: 1
      maxReplicas: 1
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-worker
              image: ghcr.io/YOUR_ORG/twostream:0.1.0-cpu # fill in: your registry
              workingDir: /home/ray/twostream
              env:
                # The tracking server of infra/mlflow/k8s (Service mlflow, namespace mlops).
                - name: MLFLOW_TRACKING_URI
                  value: http://mlflow.mlops.svc.cluster.local:5000
                # Optional S3 access, for shards in s3:// (secrets.example.yaml).
                - name: AWS_ACCESS_KEY_ID
                  valueFrom:
                    secretKeyRef: {name: twostream-s3, key: AWS_ACCESS_KEY_ID, optional: true}
                - name: AWS_SECRET_ACCESS_KEY
                  valueFrom:
                    secretKeyRef: {name: twostream-s3, key: AWS_SECRET_ACCESS_KEY, optional: true}
                - name: AWS_ENDPOINT_URL
                  valueFrom:
                    secretKeyRef: {name: twostream-s3, key: AWS_ENDPOINT_URL, optional: true}
                - name: AWS_DEFAULT_REGION
                  valueFrom:
                    secretKeyRef: {name: twostream-s3, key: AWS_DEFAULT_REGION, optional: true}
              resources:
                requests: {cpu: "6", memory: 128Gi}
                limits: {cpu: "6", memory: 128Gi}
              volumeMounts:
                - {name: dshm, mountPath: /dev/shm}
                - {name: data, mountPath: /data}
          volumes:
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 40Gi}
            - name: data
              persistentVolumeClaim: {claimName: twostream-data}
