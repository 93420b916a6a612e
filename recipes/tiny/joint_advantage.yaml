# The tiny joint world-action model conditioned on the stage-advantage indicator ([Chi0]): a learned
# embedding of I in {0, 1} added to every state token, replaced by "unknown" in 10% of the training
# samples, deployed "positive". Needs a labelled dataset:
#   wam-data advantage label --checkpoint runs/tiny/advantage/checkpoint-600 --data DIR
#   wam-train recipes/tiny/joint_advantage.yaml data.path=DIR
base: joint.yaml
output_dir: runs/tiny/joint_advantage
model:
  advantage_condition: true
  advantage_dropout: 0.1
  advantage_deploy: positive
data:
  advantage_key: advantage
