# The trainer's own test task (wam/training/toy.py): a small MLP regression, seconds on CPU.
task: wam.training.toy:ToyTask
output_dir: runs/toy
max_steps: 40
batch_size: 8
mixed_precision: fp32
save_every: 20
log_every: 5
num_workers: 0
optim:
  lr: 3.0e-3
  weight_decay: 1.0e-5
  warmup_ratio: 0.05
  schedule: cosine
model:
  hidden: 64
data:
  n_samples: 256
