# The privileged-state flow policy (wam/policies/state_flow_policy): robot state + scene object poses + instruction ->
# a 16-step action chunk by flow matching; one model for one task or a whole suite. Data: any dataset
# `wam-data collect` wrote (it always records observation.environment_state), fastest without cameras:
#   wam-data collect --suites libero_spatial --episodes 40 --init sampled --first-trial 1000 \
#       --cameras none --only-success --workers 2 --out datasets/state/libero_spatial
#   wam-train recipes/state/libero_spatial.yaml data.path=datasets/state/libero_spatial
#   wam-eval --policy runs/state/libero_spatial/checkpoint-N --suites libero_spatial --trials 50 \
#       --workers 2 --out runs/eval/state_spatial     # runs with the suite recipe's `execution`
task: state_flow_policy
max_steps: 6000
batch_size: 128
mixed_precision: fp32  # bf16 is slower than fp32 on CPU for a model this small
seed: 0
cpu_threads: 1  # a 1.85 M-parameter model: one thread is as fast idle and far faster on a busy machine
save_every: 2000
keep_last: 3
log_every: 100
eval_every: 1000
eval_batches: 8
num_workers: 0  # samples are in memory; a worker would only add IPC
optim:
  lr: 3.0e-4
  weight_decay: 1.0e-4
  warmup_ratio: 0.03
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
logging:
  tensorboard: false
model:
  horizon: 16
  action_patch: 2
  dim: 128
  heads: 4
  encoder_layers: 2
  expert_layers: 3
  time_sampling: uniform
  flow_samples: 1
  inference_steps: 10
data:
  path: datasets/state  # override: data.path=DIR
  val_episodes: 1
