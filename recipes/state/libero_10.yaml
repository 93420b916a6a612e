# The privileged-state flow policy on libero_10: one model for the suite's ten tasks (see _base.yaml).
base: _base.yaml
output_dir: runs/state/libero_10
execution: sync:1  # re-plan every step (how chosen: benchmarks/results/state_policy.md)
data:
  path: datasets/state/libero_10  # override: data.path=DIR
