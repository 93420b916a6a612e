# The privileged-state flow policy on libero_spatial: one model for the suite's ten tasks (see _base.yaml).
base: _base.yaml
output_dir: runs/state/libero_spatial
execution: sync:4  # re-plan every 4 of 16 actions (benchmarks/results/state_policy.md)
data:
  path: datasets/state/libero_spatial  # override: data.path=DIR
