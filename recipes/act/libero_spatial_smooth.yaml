# ACTSmooth on libero_spatial ([ACTSmooth]): a past prefix of k = 4 commanded actions, a future prefix of up to D = 2
# committed ones, actions relative to the anchor a_t, all delays trained at once; run asynchronously with the
# committed prefix (prefix_async, threshold = D). For the injected-delay rows: model.max_delay=8.
base: _base.yaml
output_dir: runs/act/libero_spatial_smooth
execution: prefix_async
model:
  past_prefix: 4
  max_delay: 2
  relative_actions: true
data:
  path: datasets/state/libero_spatial  # override: data.path=DIR
