# The continuation router over Legato-style continuation on its checkpoint (libero_spatial, d = 4):
# its labels and the results in benchmarks/results/latency.md (Adaptive Continuation Routing).
#   wam-train recipes/router/libero_spatial_legato.yaml data.path=runs/router/spatial_legato_labels
base: _base.yaml
output_dir: runs/router/spatial_legato
data:
  val_episodes: 10
