# [WAM-AC]'s training set-up (Section 4 "Training" and Appendix C), shared by
# recipes/libero/<variant>.yaml: Wan2.2-TI2V-5B full fine-tune (frozen VAE and UMT5), two views side by
# side at 160x320, 33-frame clips (1 context frame + 4 blocks of 8 frames = 9 latent frames), 24-step
# action chunks, AdamW lr 1e-5 / weight decay 1e-5 / warm-up ratio 0.05, bf16, per-device batch 1,
# seed 42, 40k steps, a checkpoint every 1000 steps. Launch on one node, seven GPUs training:
#   accelerate launch --config_file recipes/accelerate/zero2.yaml scripts/train.py \
#       recipes/libero/joint.yaml model.pretrained=PATH/Wan2.2-TI2V-5B-Diffusers data.path=PATH/libero
# and on the eighth GPU: CUDA_VISIBLE_DEVICES=7 wam-eval watch runs/libero/joint --every 10000
task: world_action_model
max_steps: 40000
batch_size: 1  # per device; 7 ranks -> a global batch of 7
grad_accum: 1
mixed_precision: bf16
gradient_checkpointing: false  # ~850 tokens per clip: activations are small next to the 5B weights
seed: 42
save_every: 1000
keep_last: 2  # full checkpoints (with optimizer state) to resume from
keep_old_weights: true  # every older checkpoint keeps its weights (~10 GB in bf16) for wam-eval curve
log_every: 10
num_workers: 4
optim:
  lr: 1.0e-5
  weight_decay: 1.0e-5
  warmup_ratio: 0.05
  schedule: cosine  # [WAM-AC] states only the warm-up ratio; set optim.schedule=constant to keep lr flat
  grad_clip: 1.0
model:
  pretrained: checkpoints/Wan2.2-TI2V-5B-Diffusers  # diffusers folder: transformer/, vae/, text_encoder/, tokenizer/
  backbone:  # Wan2.2-TI2V-5B (4,999,787,712 parameters); must match PRETRAINED/transformer/config.json
    num_layers: 30
    num_attention_heads: 24
    attention_head_dim: 128
    ffn_dim: 14336
    in_channels: 48
    out_channels: 48
    text_dim: 4096
    freq_dim: 256
    patch_size: [1, 2, 2]
    cross_attn_norm: true
    qk_norm: rms_norm_across_heads
    eps: 1.0e-6
    rope_max_seq_len: 1024
  image_size: [160, 320]
  n_blocks: 4
  frames_per_block: 8
  action_horizon: 24
  codec: wan_vae
  text_encoder: umt5
  text_len: 512
  window: 4  # every block reads the 4 most recent context frames (the whole clip's, as teacher forcing)
  time_sampling: uniform  # tau ~ U[0, 1] ([WAM-AC] Eq. 1); Wan's option: time_sampling=shifted time_shift=5.0
  inference_steps: 10
  inference_shift: 5.0
data:
  path: datasets/libero  # a LeRobot LIBERO dataset (public set, or wam-data collect output)
  frame_stride: 3  # 8 frames span one 24-step chunk
