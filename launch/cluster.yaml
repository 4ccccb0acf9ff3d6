# Ray cluster launcher config (AWS) whose nodes run the fleet_ray image (docker/), with Ray
# token authentication on. From the repository root:
#   docker build -f docker/Dockerfile.cpu -t <registry>/fleet-ray:cpu . && docker push <registry>/fleet-ray:cpu
#   docker build -f docker/Dockerfile.gpu -t <registry>/fleet-ray:gpu . && docker push <registry>/fleet-ray:gpu
#   (edit the two image names below)
#   ray get-auth-token --generate >/dev/null     # ~/.ray/auth_token, copied to every node below
#   ray up -y launch/cluster.yaml
#   ray dashboard launch/cluster.yaml &          # forwards the head's dashboard to 127.0.0.1:8265
#   PRESET=paper launch/submit.sh scenario=s2_suburban fleet.size=10   # or launch/sweep_s2.sh
#   ray rsync-down launch/cluster.yaml /home/ray/fleet_ray_runs ./cluster_runs
#   ray down -y launch/cluster.yaml
cluster_name: fleet-ray
max_workers: 10
upscaling_speed: 1.0
idle_timeout_minutes: 10

docker:
  image: <registry>/fleet-ray:cpu
  container_name: fleet_ray
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536
    - --shm-size=8g

provider:
  type: aws
  region: us-west-2
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    resources: {}
    node_config:
      InstanceType: m5.2xlarge
  cpu_worker:  # vehicles: one CPU each at paper scale (ray.num_cpus_per_vehicle=1)
    min_workers: 0
    max_workers: 8
    resources: {}
    node_config:
      InstanceType: c5.9xlarge
  gpu_worker:  # coordinator / central learner on a GPU (ray.num_gpus_coordinator=1, sharing.device=cuda)
    min_workers: 0
    max_workers: 2
    resources: {}
    docker:
      worker_image: <registry>/fleet-ray:gpu
      worker_run_options: ["--gpus all"]
    node_config:
      InstanceType: g5.2xlarge

head_node_type: head

# The token of `ray get-auth-token --generate` on every node, where Ray looks by default.
file_mounts:
  /home/ray/.ray/auth_token: ~/.ray/auth_token

head_start_ray_commands:
  - ray stop
  - >-
    export RAY_AUTH_MODE=token;
    ray start --head --port=6379 --dashboard-host=0.0.0.0 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - >-
    export RAY_AUTH_MODE=token;
    ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076 --disable-usage-stats
