# Vanilla ACT on libero_spatial: one model for the suite's ten tasks, whole chunks (see _base.yaml).
base: _base.yaml
output_dir: runs/act/libero_spatial
execution: sync
data:
  path: datasets/state/libero_spatial  # override: data.path=DIR
