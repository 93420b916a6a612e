# Tiny CPU version of [WAM-AC]'s self_feedback variant. Self-feedback: joint denoising with the video target one block ahead.
base: _base.yaml
output_dir: runs/tiny/self_feedback
model:
  align: 1.0
  condition: true
  self_feedback: true
