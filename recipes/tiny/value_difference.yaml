# The value-difference baseline of the Stage Advantage comparison: V(s) in [0, 1] trained on the same
# pairs with the same encoder and loop as recipes/tiny/advantage.yaml, A = V(s') - V(s). [Chi0]'s
# baseline has no stage label (global progress); model.use_stage=true gives V(s | g) per frame.
#   wam-train recipes/tiny/value_difference.yaml data.path=DIR
base: advantage.yaml
output_dir: runs/tiny/value_difference
model:
  objective: value
  use_stage: false
