# [WAM-AC]'s joint variant at full scale. Joint denoising (row 3): lambda = 1, action and video blocks attend to each other.
base: _base.yaml
output_dir: runs/libero/joint
model:
  align: 1.0
  condition: true
  self_feedback: false
