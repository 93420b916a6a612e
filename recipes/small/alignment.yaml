# Small CPU scale of [WAM-AC]'s alignment variant. Representation alignment: video loss on, the action cannot read the video.
base: _base.yaml
output_dir: runs/small/alignment
model:
  align: 1.0
  condition: false
  self_feedback: false
