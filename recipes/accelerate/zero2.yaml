# DeepSpeed ZeRO-2 ([DeepSpeed]; optimizer state and gradients partitioned over the ranks), [WAM-AC]'s set-up:
# seven training GPUs, per-device batch 1, bf16; the eighth GPU runs `wam-eval watch RUN`.
# Launch from the repository root (the JSON path below is relative to it):
#   accelerate launch --config_file recipes/accelerate/zero2.yaml scripts/train.py recipes/libero/joint.yaml ...
# The JSON's "auto" entries (precision, micro-batch, accumulation, clipping) are filled from the recipe.
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
deepspeed_config:
  deepspeed_config_file: recipes/accelerate/zero2.json
  zero3_init_flag: false
num_machines: 1
machine_rank: 0
num_processes: 7
gpu_ids: "0,1,2,3,4,5,6"
main_training_function: main
rdzv_backend: static
same_network: true
use_cpu: false
