# Tiny CPU version of [WAM-AC]'s action_only variant. Action-only baseline: no video tokens, lambda = 0 (Section 3).
base: _base.yaml
output_dir: runs/tiny/action_only
model:
  align: 0.0
  condition: false
  self_feedback: false
