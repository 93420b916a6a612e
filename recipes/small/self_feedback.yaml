# Small CPU scale of [WAM-AC]'s self_feedback variant. Self-feedback: joint denoising with the video target one block ahead, the generated block fed back.
base: _base.yaml
output_dir: runs/small/self_feedback
model:
  align: 1.0
  condition: true
  self_feedback: true
