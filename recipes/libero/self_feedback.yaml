# [WAM-AC]'s self_feedback variant at full scale. Self-feedback (row 4): joint denoising with the video target one block ahead of the action.
base: _base.yaml
output_dir: runs/libero/self_feedback
model:
  align: 1.0
  condition: true
  self_feedback: true
