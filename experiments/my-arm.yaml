# Your own arm on the spatial task: a 3-joint arm written as an MJCF file
# (arms/three_joint_arm.xml: base yaw, shoulder and elbow pitch, capsules, the site "tip"),
# trained like the built-in Panda:
#
#   forcerl train experiments/my-arm.yaml
#
# scene.model is the arm's file (a relative path is taken from this file's folder) and
# scene.tool_site the site where forcerl puts the tool; the arm is the chain of joints from the
# world to that site.  forcerl removes the model's actuators (it applies the joint torques
# itself) and sets gravity compensation and joint damping from the controller section.
# The task and the learner are the preset panda's (a 3 cm clearance, 10 directions of 20 N,
# the table of 4 cm bins); the rest is config/spatial.py's defaults (forcerl validate
# experiments/my-arm.yaml --explain).
name: my-arm
seed: 0
scene:
  model: arms/three_joint_arm.xml
  tool_site: tip
  task: plate
  clearance: 0.03
control:
  actions: discrete
  n_actions: 10
  force: 20.0
learning:
  algorithm: q_learning
  tool_bin_width: 0.04
  learning_rate: count
  alpha: 0.1
  epsilon: 0.05
  epsilon_decay: 0.0
episodes:
  count: 3000
  steps: 40
evaluation:
  eval_every: 500
  eval_starts: 50
