# Vanilla ACT on libero_object: one model for the suite's ten tasks, whole chunks (see _base.yaml).
base: _base.yaml
output_dir: runs/act/libero_object
execution: sync
data:
  path: datasets/state/libero_object  # override: data.path=DIR
