# ACT on the privileged state (wam/policies/act): robot state + scene object poses + instruction -> a 20-step
# action chunk (1 s at LIBERO's 20 Hz) in one forward pass, L1 loss, the CVAE latent off ([ACTSmooth] trains
# without it; model.use_vae=true turns it on). Data: the privileged-state datasets of recipes/state/_base.yaml.
#   wam-train recipes/act/libero_spatial.yaml data.path=datasets/state/libero_spatial
#   wam-eval --policy runs/act/libero_spatial/checkpoint-N --suites libero_spatial --workers 2 --out runs/eval/act
task: act
max_steps: 4000  # 4000 x 64 samples: ACTSmooth trains in about 30 min on one core (benchmarks/results/act.md)
batch_size: 64
mixed_precision: fp32
seed: 0
cpu_threads: 1
save_every: 2000
keep_last: 3
log_every: 100
eval_every: 1000
eval_batches: 8
num_workers: 0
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
  chunk: 20
  dim: 128
  heads: 4
  encoder_layers: 2
  decoder_layers: 2
  use_vae: false
  kl_weight: 10.0
data:
  path: datasets/state  # override: data.path=DIR
  val_episodes: 1
