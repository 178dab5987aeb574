# Ingest D1M-style fleet sessions (<root>/<session>/images/<timestamp_ns>.jpg + intrinsics.json)
# from /data/raw/d1m into webdataset shards in /data/shards/d1m, on CPU workers only.
#
#   kubectl apply -f infra/kuberay/rayjob-ingest.yaml
#   kubectl -n twostream logs -f job/ingest-d1m            # the submitter: the job's output
#
# Rerunning it resumes: sessions recorded in /data/shards/d1m/_sessions/ are skipped. Other
# sources, same cluster (replace the entrypoint, or `ray job submit` them to the cluster of
# raycluster.yaml; see infra/README.md):
#   python jobs/ingest.py --source cityscapes --input /data/raw/cityscapes --out /data/shards/cityscapes --resize 320x320
#   python jobs/ingest.py --source kitti-odometry --input /data/raw/kitti-finetune --out /data/shards/kitti --resize 320x320 --shard-samples 250 --val-fraction 0
#
# --resize 320x320 stores frames at the paper preset's network input, so the training loader
# decodes small JPEGs; leave it out to keep full-resolution shards. Shards: --shard-samples
# (default 1000) per shard, one shard at least per session; the training job needs at least
# --workers train shards (it checks), and more shards than workers x --loader-workers keeps the
# loader workers of one rank on different files (infra/README.md).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: ingest-d1m
  namespace: twostream
  labels:
    app.kubernetes.io/part-of: twostream
    twostream/stage: ingest
    twostream/dataset: d1m
spec:
  # Only flags that the job's parser accepts (tests/infra/test_manifest_commands.py parses this
  # line with it). The code is in the image: no runtimeEnv working_dir to upload.
  entrypoint: >-
    python jobs/ingest.py --source sessions
    --input /data/raw/d1m --out /data/shards/d1m
    --resize 320x320 --shard-samples 1000
  submissionMode: K8sJobMode # a submitter Job runs `ray job submit` and follows the logs
  shutdownAfterJobFinishes: true # delete the RayCluster when the job ends...
  ttlSecondsAfterFinished: 600 # ...10 minutes later, to read its logs first
  activeDeadlineSeconds: 21600
  # Each retry brings up a new RayCluster and runs the entrypoint again; it skips the sessions
  # already recorded in /data/shards/d1m/_sessions/.
  backoffLimit: 1
  rayClusterSpec:
    rayVersion: "2.61.0" # the images' Ray (pyproject.toml pins ray==2.61.0)
    authOptions:
      mode: token # KubeRay >= 1.5.1: generated token, also given to the submitter
    headGroupSpec:
      rayStartParams:
        num-cpus: "0" # the driver (this entrypoint) runs here; no workers or tasks on the head
        dashboard-host: "0.0.0.0"
      template:
        spec:
          containers:
            - name: ray-head
              image: ghcr.io/YOUR_ORG/twostream:0.1.0-cpu # fill in: your registry (infra/docker)
              workingDir: /home/ray/twostream # where `python jobs/NAME.py` resolves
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
                - {name: data, mountPath: /data}
          volumes:
            - name: dshm # Ray's object store (docs/ecosystem.md #23)
              emptyDir: {medium: Memory, sizeLimit: 8Gi}
            - name: data
              persistentVolumeClaim: {claimName: twostream-data}
    workerGroupSpecs:
      # One Ray task (1 CPU) per session, and each task holds its whole session in memory
      # (ingest/session.py): memory per pod >= CPUs x the largest session's JPEG bytes (about 1.5x
      # with --resize). 4 pods x 6 CPUs = 24 tasks at once: the paper's D1M has 24 sessions.
      - groupName: cpu
        replicas: 4
        minReplicas: 4
        maxReplicas: 4
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: ghcr.io/YOUR_ORG/twostream:0.1.0-cpu # fill in: your registry (infra/docker)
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
