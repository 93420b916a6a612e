# The privileged-state flow policy on libero_10: one model for the suite's ten tasks (see _base.yaml).
base: _base.yaml
output_dir: runs/state/libero_10
data:
  path: datasets/state/libero_10  # override: data.path=DIR
