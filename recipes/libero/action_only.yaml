# [WAM-AC]'s action_only variant at full scale. Action-only baseline (Table 1 row 1): lambda = 0, no video tokens; the action reads context, text and state.
base: _base.yaml
output_dir: runs/libero/action_only
model:
  align: 0.0
  condition: false
  self_feedback: false
