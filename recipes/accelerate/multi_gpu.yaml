# Data-parallel DDP on one node. [WAM-AC]'s layout: seven GPUs train, the eighth evaluates checkpoints
# as they are saved (`CUDA_VISIBLE_DEVICES=7 wam-eval watch RUN ...`). Launch from the repository root:
#   accelerate launch --config_file recipes/accelerate/multi_gpu.yaml scripts/train.py RECIPE key=value ...
# Change num_processes / gpu_ids (or pass --num_processes N) for another node size.
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
num_machines: 1
machine_rank: 0
num_processes: 7
gpu_ids: "0,1,2,3,4,5,6"
main_training_function: main
rdzv_backend: static
same_network: true
use_cpu: false
