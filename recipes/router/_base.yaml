# The continuation router (wam/policies/continuation_router, [LIBERO-LQ]'s ACR): RETAIN or RELEASE per
# replanning boundary from the policy's pooled encoding z_k and the previous chunk's tail R_k. Its data is a
# label folder of forked rollouts for one base checkpoint, scheme and delay:
#   wam-eval router-labels --policy CKPT --execution rtc:execute=4 --delay 4 --suite libero_spatial \
#       --trials 6 --out LABELS --workers 2
#   wam-train recipes/router/libero_spatial_rtc.yaml data.path=LABELS   (or a recipe of your own on _base.yaml)
#   wam-eval --policy CKPT --execution acr:router=runs/router/NAME/checkpoint-600 --delay 4 ...
task: continuation_router
output_dir: runs/router/default
max_steps: 600
batch_size: 32
mixed_precision: fp32
seed: 0
cpu_threads: 1
save_every: 200
keep_last: 3
log_every: 100
eval_every: 100
eval_batches: 4
num_workers: 0
optim:
  lr: 1.0e-3
  weight_decay: 1.0e-2
  warmup_ratio: 0.05
  schedule: cosine
  min_lr_ratio: 0.05
  grad_clip: 1.0
logging:
  tensorboard: false
model:
  hidden: 128
  layers: 2
  dropout: 0.2
data:
  val_episodes: 0
