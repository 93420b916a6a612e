# The privileged-state flow policy on libero_spatial: one model for the suite's ten tasks (see _base.yaml).
base: _base.yaml
output_dir: runs/state/libero_spatial
data:
  path: datasets/state/libero_spatial  # override: data.path=DIR
