# One GPU, no distributed wrapper. Launch from the repository root:
#   accelerate launch --config_file recipes/accelerate/single_gpu.yaml scripts/train.py RECIPE key=value ...
# Precision, batch size, accumulation and clipping come from the recipe (mixed_precision, batch_size,
# grad_accum, optim.grad_clip), not from this file.
compute_environment: LOCAL_MACHINE
distributed_type: "NO"
num_machines: 1
num_processes: 1
gpu_ids: "0"
main_training_function: main
rdzv_backend: static
same_network: true
use_cpu: false
