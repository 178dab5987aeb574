# Ray cluster launcher on AWS EC2 (for users without Kubernetes): a CPU head and GPU workers, each
# running the project image (infra/docker) in Docker, with a shared EFS/NFS file system at /data.
#
#   ray up infra/cluster/aws.yaml            # ships this machine's Ray auth token (auth_mode)
#   ray dashboard infra/cluster/aws.yaml     # port-forwards 8265 to localhost
#   RAY_ADDRESS=http://127.0.0.1:8265 ray job submit -- python jobs/pretrain.py ...
#   ray down infra/cluster/aws.yaml
#
# Every "fill in" below is a placeholder. The image holds the code and its pinned dependencies,
# so there are no setup commands; the job entrypoints run from the image's WORKDIR
# (/home/ray/twostream), where `ray start` runs inside the container.
cluster_name: twostream

# Ray 2.61 has token auth on by default (docs/ecosystem.md #19): `ray up` ships the local token
# (~/.ray/auth_token, RAY_AUTH_TOKEN or RAY_AUTH_TOKEN_PATH) to the head, which passes it on.
auth_mode: token

max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2 # fill in
  availability_zone: us-west-2a # fill in: the zone of your EFS mount target
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

docker:
  image: ghcr.io/YOUR_ORG/twostream:0.1.0-cuda # fill in: your registry (infra/docker)
  container_name: ray_container
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536
    - --volume=/data:/data # the EFS mount of initialization_commands
    - --env=MLFLOW_TRACKING_URI=http://mlflow.internal.example:5000 # fill in: infra/mlflow
  # Ray's object store lives in /dev/shm (docs/ecosystem.md #23): about 30 % of each node's memory
  # (m6i.2xlarge: 32 GiB, g5.12xlarge: 192 GiB). Given here, it also turns off the launcher's
  # own shm-size guess.
  head_run_options:
    - --shm-size=10g
  worker_run_options:
    - --shm-size=60g
  # GPUs: the launcher adds --runtime=nvidia when the host has the NVIDIA container runtime
  # (the Deep Learning Base AMIs ship it). Elsewhere add `--gpus all` to worker_run_options.
  # RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER must not be set here: =0 pins Ray to 127.0.0.1.

# On the host, before Docker starts: mount the shared file system that holds
# /data/raw, /data/shards and /data/runs (Ray Train's storage must be shared by all nodes).
initialization_commands:
  - >-
    sudo mkdir -p /data && (mountpoint -q /data || sudo mount -t nfs4
    -o nfsvers=4.1,rsize=1048576,wsize=1048576,hard,timeo=600,retrans=2,noresvport
    fs-0123456789abcdef0.efs.us-west-2.amazonaws.com:/ /data)

setup_commands: [] # the image has everything

available_node_types:
  head:
    # CPU 0: no training workers or tasks on the head; the job drivers run here.
    resources: {CPU: 0}
    node_config:
      InstanceType: m6i.2xlarge
      ImageId: ami-0123456789abcdef0 # fill in: an Ubuntu Deep Learning Base GPU AMI (Docker)
      IamInstanceProfile:
        Arn: arn:aws:iam::123456789012:instance-profile/ray-head # fill in (S3 access, if any)
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 200}
  gpu:
    min_workers: 2
    max_workers: 2
    # 2 x 4 A10G = the 8 DDP ranks of `python jobs/pretrain.py --workers 8 --gpus-per-worker 1
    # --cpus-per-worker 8` (48 vCPUs per node; Ray detects CPUs and GPUs itself).
    resources: {}
    node_config:
      InstanceType: g5.12xlarge # fill in: any GPU type; the driver must support CUDA 13.0
      ImageId: ami-0123456789abcdef0 # fill in: the same AMI
      IamInstanceProfile:
        Arn: arn:aws:iam::123456789012:instance-profile/ray-worker # fill in
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 500}

head_node_type: head

head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536; ray start --head --port=6379 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml --dashboard-host=0.0.0.0

worker_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
