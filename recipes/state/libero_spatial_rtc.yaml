# Training-time real-time chunking ([LIBERO-LQ] Table 1, wam/core/training_time_rtc.py) on libero_spatial: the
# suite's recipe with each sample's first d ~ U{0..8} actions given as a clean committed prefix and left out of
# the loss, so the checkpoint continues the actions committed while a query is in flight (d <= 8, the latency
# study's largest delay). At d = 0 `rtc_trained:execute=4` is `sync:4` exactly (nothing is committed).
#   wam-train recipes/state/libero_spatial_rtc.yaml data.path=DIR
#   wam-eval --policy runs/state/libero_spatial_rtc/checkpoint-6000 --delay 4 --execution rtc_trained:execute=4 ...
base: libero_spatial.yaml
output_dir: runs/state/libero_spatial_rtc
execution: rtc_trained:execute=4
model:
  rtc_max_delay: 8
