# Ray cluster-launcher config for dldrl: a CPU head (ITS coordinator, MLflow
# client), CPU rollout workers that roll the upper policy and write lower-layer
# shards, and GPU learners that train each layer.
#
#   ray up ray_cluster.yaml
#   ray job submit --address http://<head>:8265 --working-dir . -- \
#       python pipeline/run_its.py --config configs/<name> --store /mnt/shared/dldrl
#
# The store must be a filesystem every node mounts (EFS, NFS): learners write
# their checkpoints there with torch.save; shards could live on any pyarrow FS.
#
# Token authentication is on (Ray 2.61 default); the head generates the token.
cluster_name: dldrl
max_workers: 10
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: eu-west-1
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  head_cpu:
    resources: {"CPU": 0}  # schedules nothing itself: coordinator only
    node_config:
      InstanceType: m6i.2xlarge
      ImageId: ami-0a2dbd5f1e2a8a0c1  # Deep Learning Base AMI (Ubuntu 22.04); set your region's
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 200}
  rollout_cpu:
    min_workers: 0
    max_workers: 8
    resources: {"CPU": 16, "rollout": 1}
    node_config:
      InstanceType: c6i.4xlarge
      ImageId: ami-0a2dbd5f1e2a8a0c1
  learner_gpu:
    min_workers: 0
    max_workers: 2
    resources: {"CPU": 8, "GPU": 1, "learner": 1}
    node_config:
      InstanceType: g5.2xlarge
      ImageId: ami-0a2dbd5f1e2a8a0c1

head_node_type: head_cpu

file_mounts:
  /home/ubuntu/dldrl: .

rsync_exclude:
  - "**/.git"
  - "**/.venv"
  - "**/runs"
  - "**/mlruns"

initialization_commands: []

setup_commands:
  - sudo apt-get update -y && sudo apt-get install -y python3.11 python3.11-venv make
  # The same install as `make test`, without running the tests.
  - cd /home/ubuntu/dldrl && make .venv/.installed PY=python3.11
  - echo 'export PATH=/home/ubuntu/dldrl/.venv/bin:$PATH' >> ~/.bashrc

head_setup_commands: []
worker_setup_commands: []

head_start_ray_commands:
  - ray stop
  - ray get-auth-token --generate
  - ray start --head --port=6379 --dashboard-host=0.0.0.0 --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379
