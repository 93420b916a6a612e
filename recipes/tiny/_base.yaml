# Shared by the tiny CPU recipes (recipes/tiny/<variant>.yaml): the same world-action model and loop as
# recipes/libero/, shrunk to run a few steps per second on 2 CPU cores — a 2-layer Wan backbone
# (2 heads x 32), a pixel-patch codec instead of the Wan VAE, a byte-level text stand-in instead of UMT5,
# two 64x64 views side by side. The clip geometry is [WAM-AC]'s: 1 context frame + 4 blocks of 8 frames,
# 24-step action chunks. Train on any LeRobot dataset, e.g. one made by
#   wam-data collect --policy oracle --suites libero_spatial --tasks 0 --episodes 2 --out DIR
# then: wam-train recipes/tiny/joint.yaml data.path=DIR
task: world_action_model
max_steps: 20
batch_size: 2
grad_accum: 1
mixed_precision: fp32  # bf16 is slower than fp32 on CPU for models this small
seed: 42
save_every: 10
keep_last: 2
log_every: 1
num_workers: 1
optim:
  lr: 3.0e-4
  weight_decay: 1.0e-5
  warmup_ratio: 0.05
  schedule: cosine
  grad_clip: 1.0
model:
  backbone:
    num_layers: 2
    num_attention_heads: 2
    attention_head_dim: 32
    ffn_dim: 128
    in_channels: 768  # 3 x pixel_patch^2
    out_channels: 768
    text_dim: 32
    freq_dim: 64
  image_size: [64, 128]
  n_blocks: 4
  frames_per_block: 8
  action_horizon: 24
  window: 4  # context frames (one per block, the present and the 3 before it) each block reads
  time_sampling: uniform  # tau ~ U[0, 1] ([WAM-AC] Eq. 1)
  codec: pixel_patch
  pixel_patch: 16
  text_encoder: byte
  text_len: 32
  inference_steps: 5
data:
  path: datasets/tiny  # override: data.path=DIR
  frame_stride: 3
