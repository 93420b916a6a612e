# ZeRO-2 on two CPU processes (tests, laptops): same JSON as zero2.yaml, gloo backend (set by the
# trainer on CPU). Use a recipe with mixed_precision=fp32:
#   accelerate launch --config_file recipes/accelerate/cpu_zero2.yaml scripts/train.py recipes/tiny/joint.yaml ...
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
deepspeed_config:
  deepspeed_config_file: recipes/accelerate/zero2.json
  zero3_init_flag: false
num_machines: 1
machine_rank: 0
num_processes: 2
main_training_function: main
rdzv_backend: static
same_network: true
use_cpu: false  # DeepSpeed needs this false; with no GPU the trainer picks gloo on CPU
