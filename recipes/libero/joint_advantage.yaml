# The joint world-action model at [WAM-AC]'s scale, conditioned on the stage-advantage indicator ([Chi0]; see
# recipes/tiny/joint_advantage.yaml); train on a dataset labelled by `wam-data advantage label`.
base: joint.yaml
output_dir: runs/libero/joint_advantage
model:
  advantage_condition: true
  advantage_dropout: 0.1
  advantage_deploy: positive
data:
  advantage_key: advantage
