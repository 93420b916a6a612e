# Tiny CPU version of [WAM-AC]'s alignment variant. Representation alignment: video loss on, action cannot read the video.
base: _base.yaml
output_dir: runs/tiny/alignment
model:
  align: 1.0
  condition: false
  self_feedback: false
