# [WAM-AC]'s alignment variant at full scale. Representation alignment (row 2): lambda = 1, the video loss trains the backbone, the action cannot read the video.
base: _base.yaml
output_dir: runs/libero/alignment
model:
  align: 1.0
  condition: false
  self_feedback: false
