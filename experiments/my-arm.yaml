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
# Everything else is the preset panda's (forcerl validate experiments/my-arm.yaml --explain).
name: my-arm
seed: 0
scene:
  model: arms/three_joint_arm.xml
  tool_site: tip
  task: plate
control:
  actions: discrete
  n_actions: 26
  force: 10.0
learning:
  algorithm: q_learning
episodes:
  count: 3000
  steps: 60
