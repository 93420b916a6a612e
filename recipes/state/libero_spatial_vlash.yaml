# VLASH ([LIBERO-LQ] Table 1; wam/core/osc_rollforward.py) on libero_spatial: the suite's recipe trained to
# predict from the robot state Δ ~ U{0..8} steps ahead (the scene as observed, the targets a[t+Δ : t+Δ+16]),
# two offsets per sample packed over the shared observation. At inference `vlash:execute=4` rolls the observed
# state forward through the actions committed while a query is in flight; at d = 0 it is `sync:4` exactly.
#   wam-train recipes/state/libero_spatial_vlash.yaml data.path=DIR
#   wam-eval --policy runs/state/libero_spatial_vlash/checkpoint-6000 --delay 4 --execution vlash:execute=4 ...
base: libero_spatial.yaml
output_dir: runs/state/libero_spatial_vlash
execution: vlash:execute=4
model:
  vlash_max_offset: 8
  vlash_offsets: 2
