# Self-supervised pre-training on Cityscapes sequences (about 88K images; the paper pre-trains
# about 50 epochs) with the paper preset, on 8 GPUs. Ingest first (rayjob-ingest.yaml names the
# Cityscapes command): /data/raw/cityscapes holds leftImg8bit_sequence/ and camera/.
#
#   kubectl apply -f infra/kuberay/rayjob-pretrain-cityscapes.yaml
#
# Batch as in rayjob-pretrain-d1m.yaml; 50 epochs stay below the preset's 80-epoch StepLR step,
# so the LR stays constant. Experiment: pretrain-cityscapes.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: pretrain-cityscapes
  namespace: twostream
  labels:
    app.kubernetes.io/part-of: twostream
    twostream/stage: pretrain
    twostream/dataset: cityscapes
spec:
  # Only flags that the job's parser accepts (tests/infra/test_manifest_commands.py parses this
  # line with it). The code is in the image: no runtimeEnv working_dir to upload.
  entrypoint: >-
    python jobs/pretrain.py --shards /data/shards/cityscapes
    --storage /data/runs
    --workers 8 --gpus-per-worker 1 --cpus-per-worker 8 --loader-workers 6
    --preset paper --config infra/experiments/pretrain-cityscapes.toml --max-failures 3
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
