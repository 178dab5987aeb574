# Self-supervised pre-training on D1M (1M frames in 24 sessions; the paper pre-trains about 5
# epochs) with the paper preset (320x320, batch 8 in total, Adam 1e-3 / 5e-4), on 8 GPUs.
#
#   kubectl apply -f infra/kuberay/rayjob-pretrain-d1m.yaml
#   kubectl -n twostream logs -f job/pretrain-d1m          # progress line; at the end the run id
#
# optim.batch_size (8) is the batch over all ranks and must divide by --workers: 8 ranks take
# 1 sample each per step, and 8 is the most GPUs this preset can use (more: raise
# optim.batch_size, a departure from the paper). The paper gives no pre-training LR schedule;
# with 5 epochs the preset's StepLR (halve every 80 epochs) keeps the LR constant. Wall time and
# GPU-hours: infra/README.md. The mlflow run lands in experiment pretrain-d1m; note its run id
# (printed as `mlflow: run <id>`) for rayjob-finetune-kitti.yaml.
#
# Shards in an object store instead: --shards s3://YOUR_BUCKET/shards/d1m (after an ingest with
# that --out), with the twostream-s3 Secret. --storage cannot move: Ray Train needs a shared
# file system path for its checkpoints.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: pretrain-d1m
  namespace: twostream
  labels:
    app.kubernetes.io/part-of: twostream
    twostream/stage: pretrain
    twostream/dataset: d1m
spec:
  # Only flags that the job's parser accepts (tests/infra/test_manifest_commands.py parses this
  # line with it). The code is in the image: no runtimeEnv working_dir to upload.
  entrypoint: >-
    python jobs/pretrain.py --shards /data/shards/d1m
    --storage /data/runs
    --workers 8 --gpus-per-worker 1 --cpus-per-worker 8 --loader-workers 6
    --preset paper --config infra/experiments/pretrain-d1m.toml --max-failures 3
  submissionMode: K8sJobMode # a submitter Job runs `ray job submit` and follows the logs
  shutdownAfterJobFinishes: true # delete the RayCluster when the job ends...
  ttlSecondsAfterFinished: 600 # ...10 minutes later, to read its logs first
  activeDeadlineSeconds: 345600
  # Each retry brings up a new RayCluster and runs the entrypoint again; checkpoints and the
  # mlflow run id live in /data/runs/<run name>, so a retry resumes (the run name is stable).
  backoffLimit: 2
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
              image: ghcr.io/YOUR_ORG/twostream:0.1.0-cuda # fill in: your registry (infra/docker)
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
      # 2 pods x 4 GPUs = 8 DDP ranks; 32 CPUs per pod = 4 ranks x --cpus-per-worker 8 (KubeRay
      # gives Ray the limits as its CPU/GPU/memory resources).
      - groupName: gpu
        replicas: 2
        minReplicas: 2
        maxReplicas: 2
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: ghcr.io/YOUR_ORG/twostream:0.1.0-cuda # fill in: your registry (infra/docker)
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
              - name: dshm # object store + DataLoader batches; counts against the memory limit
                emptyDir: {medium: Memory, sizeLimit: 64Gi}
              - name: data
                persistentVolumeClaim: {claimName: twostream-data}
