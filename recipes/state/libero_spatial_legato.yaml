# Legato-style continuation (wam/core/training_time_rtc.py) on libero_spatial: training-time RTC (committed
# prefixes d ~ U{0..8}) plus a ramp of r ~ U{0..3} action tokens after the prefix that starts denoising from a
# mixture of the demonstration and noise. `legato:execute=4,ramp=2` retains the previous chunk's overlap this
# way, `ramp=0` releases it (= rtc_trained); at d = 0 with no chunk running yet the first query is plain.
#   wam-train recipes/state/libero_spatial_legato.yaml data.path=DIR
base: libero_spatial.yaml
output_dir: runs/state/libero_spatial_legato
execution: legato:execute=4,ramp=2
model:
  rtc_max_delay: 8
  rtc_max_ramp: 3
