# The privileged-state flow policy on all 40 tasks of the four main suites in one model (see _base.yaml):
# the object vocabulary and instructions of every suite, one dataset holding every suite's demonstrations
# (wam-data collect --suites libero_spatial libero_object libero_goal libero_10 ... --out datasets/state/libero_all).
base: _base.yaml
output_dir: runs/state/libero_all
execution: sync:1  # the setting of three of the four suites (benchmarks/results/state_policy.md)
max_steps: 12000  # four suites' data: twice the steps of one suite
save_every: 3000
data:
  path: datasets/state/libero_all  # override: data.path=DIR
