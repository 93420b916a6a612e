# The continuation router over inference-time RTC on the base flow policy (libero_spatial, d = 4):
# its labels and the results in benchmarks/results/latency.md (Adaptive Continuation Routing).
#   wam-train recipes/router/libero_spatial_rtc.yaml data.path=runs/router/spatial_rtc_labels
base: _base.yaml
output_dir: runs/router/spatial_rtc
data:
  val_episodes: 10
