# Stage Advantage estimator at LIBERO scale (one GPU): the tiny recipe's model and loop, wider and on
# 64x64 views, over a collected LIBERO dataset with stage annotations (wam-data collect / dagger).
#   wam-train recipes/libero/advantage.yaml data.path=PATH/libero_collected
#   wam-data advantage label --checkpoint runs/libero/advantage/checkpoint-20000 --data PATH/libero_collected
# The frames are decoded per pair by the loader workers (a frame cache of 273k frames x 2 views would
# need ~6.7 GB per worker); pairs are any two frames of an episode, as in [kai0].
task: stage_advantage_estimator
output_dir: runs/libero/advantage
max_steps: 20000
batch_size: 128
mixed_precision: bf16
seed: 0
save_every: 2000
keep_last: 2
log_every: 50
eval_every: 1000
eval_batches: 16
num_workers: 8
optim:
  lr: 3.0e-4
  weight_decay: 1.0e-4
  warmup_ratio: 0.02
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
model:
  objective: direct
  use_stage: true
  image_size: [64, 64]
  channels: [32, 64, 128, 128]
  dim: 256
data:
  path: datasets/libero  # override: data.path=DIR
  val_episodes: 40
  val_pairs: 2048
  delta_min: 1
  delta_max: 0
  stage_key: stage_index  # instantaneous stage (falls back after a failure); stage_max = latched
  min_stage_frames: 2  # the tracker's one-frame flickers at transitions are merged away
  cache_frames: false
