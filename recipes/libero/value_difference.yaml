# The value-difference baseline at LIBERO scale: same encoder, data and loop as advantage.yaml,
# A = V(s') - V(s) with a global (stage-free) V; model.use_stage=true gives V(s | g).
base: advantage.yaml
output_dir: runs/libero/value_difference
model:
  objective: value
  use_stage: false
