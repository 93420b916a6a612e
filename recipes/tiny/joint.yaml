# Tiny CPU version of [WAM-AC]'s joint variant. Joint denoising: video loss on, action and video blocks attend to each other.
base: _base.yaml
output_dir: runs/tiny/joint
model:
  align: 1.0
  condition: true
  self_feedback: false
