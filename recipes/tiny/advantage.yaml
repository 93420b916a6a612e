# Stage Advantage estimator ([Chi0] Eq. 3), tiny CPU size: A = f(s, s' | g) in [-1, 1] from two frames of an
# episode (views side by side, 32x32 each, + 8-D state) and the stage label g of the first.
# Trains in about a minute on 2 CPU cores. Any LeRobot dataset with a stage_index column works, e.g.
#   wam-data collect --policy oracle --suites libero_spatial --tasks 0 --episodes 8 --out DIR
# or the toy world of wam.policies.stage_advantage_estimator.synthetic; then
#   wam-train recipes/tiny/advantage.yaml data.path=DIR
#   wam-data advantage label --checkpoint runs/tiny/advantage/checkpoint-600 --data DIR
task: stage_advantage_estimator
output_dir: runs/tiny/advantage
max_steps: 600
batch_size: 32
mixed_precision: fp32  # bf16 is slower than fp32 on CPU for models this small
seed: 0
save_every: 600
keep_last: 1
log_every: 50
eval_every: 200
eval_batches: 8
num_workers: 0  # the frames are decoded once and cached in the main process
optim:
  lr: 1.0e-3
  weight_decay: 1.0e-4
  warmup_ratio: 0.05
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
logging:
  tensorboard: false
model:
  objective: direct
  use_stage: true
  image_size: [32, 32]
  channels: [16, 32, 32]
  dim: 128
data:
  path: datasets/tiny  # override: data.path=DIR
  val_episodes: 2
  val_pairs: 256
  delta_min: 1
  delta_max: 0  # any frame of the episode ([kai0]'s pairing)
  stage_key: stage_index  # instantaneous stage (falls back after a failure); stage_max = latched
  min_stage_frames: 2  # the tracker's one-frame flickers at transitions are merged away
