# Ray cluster launcher on your own machines (provider "local", manually managed): one head and
# a fixed list of GPU workers, all running the project image (infra/docker) in Docker.
#
#   ray up infra/cluster/onprem.yaml         # ships this machine's Ray auth token (auth_mode)
#   ray dashboard infra/cluster/onprem.yaml  # port-forwards 8265 to localhost
#   RAY_ADDRESS=http://127.0.0.1:8265 ray job submit -- python jobs/pretrain.py ...
#   ray down infra/cluster/onprem.yaml
#
# Prerequisites on every machine: Docker (with the NVIDIA container toolkit on GPU machines; the
# driver must support CUDA 13.0), SSH for `ssh_user` with `ssh_private_key`, and the shared file
# system mounted at /data (NFS, CephFS...): Ray Train's checkpoint storage must be shared by all
# nodes, and every rank reads its shards from it. The local provider takes no
# available_node_types: Ray detects each node's CPUs and GPUs.
cluster_name: twostream-onprem

auth_mode: token # Ray 2.61 default; `ray up` ships the local token to the head

provider:
  type: local
  head_ip: 10.0.0.10 # fill in: the head's address, reachable from every worker
  worker_ips: # fill in: the GPU machines
    - 10.0.0.11
    - 10.0.0.12

auth:
  ssh_user: ray # fill in
  ssh_private_key: ~/.ssh/id_ed25519 # fill in

docker:
  image: ghcr.io/YOUR_ORG/twostream:0.1.0-cuda # fill in: your registry (infra/docker)
  container_name: ray_container
  pull_before_run: true
  run_options:
    # Ray's object store lives in /dev/shm (docs/ecosystem.md #23): about 30 % of the
    # machine's memory.
    - --shm-size=60g # fill in for your machines
    - --ulimit nofile=65536:65536
    - --volume=/data:/data
    - --env=MLFLOW_TRACKING_URI=http://10.0.0.10:5000 # fill in: infra/mlflow/docker-compose.yaml
  # GPUs: the launcher adds --runtime=nvidia where the NVIDIA container runtime is installed;
  # otherwise add `--gpus all` to worker_run_options.
  # RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER must not be set on these machines: =0 makes every node
  # advertise 127.0.0.1, and the workers could never reach the head.

setup_commands: [] # the image has everything

head_start_ray_commands:
  - ray stop
  # --num-cpus=0: no training workers or tasks on the head; the job drivers run here.
  - >-
    ulimit -c unlimited; ray start --head --port=6379 --num-cpus=0
    --autoscaling-config=~/ray_bootstrap_config.yaml --dashboard-host=0.0.0.0

worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379
