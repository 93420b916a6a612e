# The small scale of the world-action-model study (shared by recipes/small/<variant>.yaml): between tiny
# (2 layers x 64) and [WAM-AC]'s 5B, sized to train in about 30 minutes per variant on 2 CPU cores.
# A 4-layer Wan backbone (4 heads x 32, ffn 512, 2.1 M parameters), the pixel-patch codec (16 x 16 pixel
# patches, 8 tokens per latent frame after the backbone's 2 x 2 patch), the byte-level text stand-in
# (96 bytes: every libero_spatial instruction whole), two 64 x 64 views side by side. The clip geometry
# is [WAM-AC]'s: 1 context frame + 4 blocks of 8 frames, 24-step action chunks, every block reading the
# 4 most recent context frames; tau ~ U[0, 1]. 8000 steps take ~20 min at ~6.7 steps/s on an idle 2-core
# machine. Trained on oracle demonstrations (rendered at 64 x 64, ~8 s per episode on two workers), e.g.
#   wam-data collect --policy oracle --suites libero_spatial --tasks 0 --episodes 100 --first-trial 1000 \
#       --init sampled --image-size 64 64 --only-success --workers 2 --out DIR
#   wam-train recipes/small/joint.yaml data.path=DIR
task: world_action_model
max_steps: 8000
batch_size: 8
grad_accum: 1
mixed_precision: fp32  # bf16 is slower than fp32 on CPU at this size
seed: 42
save_every: 2000
keep_last: 1
keep_old_weights: true  # every checkpoint's weights stay, for wam-eval curve
log_every: 50
num_workers: 0  # frames are decoded once and cached in the training process (data.cache_frames)
optim:
  lr: 3.0e-4
  weight_decay: 1.0e-5
  warmup_ratio: 0.05
  schedule: cosine
  min_lr_ratio: 0.1
  grad_clip: 1.0
logging:
  tensorboard: false
model:
  backbone:
    num_layers: 4
    num_attention_heads: 4
    attention_head_dim: 32
    ffn_dim: 512
    in_channels: 768  # 3 x pixel_patch^2
    out_channels: 768
    text_dim: 32
    freq_dim: 64
  image_size: [64, 128]
  n_blocks: 4
  frames_per_block: 8
  action_horizon: 24
  window: 4
  time_sampling: uniform  # tau ~ U[0, 1] ([WAM-AC] Eq. 1); time_sampling=shifted is Wan's option
  codec: pixel_patch
  pixel_patch: 16
  text_encoder: byte
  text_len: 96
  inference_steps: 10
data:
  path: datasets/small  # override: data.path=DIR
  frame_stride: 3
  cache_frames: true
