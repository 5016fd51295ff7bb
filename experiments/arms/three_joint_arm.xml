<!--
  A user's own arm for forcerl (experiments/my-arm.yaml; docs/model.md, "Your own arm"):
  a base that turns about the vertical (base_yaw), a shoulder and an elbow that pitch
  (shoulder_pitch, elbow_pitch), two 0.40 m links of capsules, and the site "tip" at the end
  of the forearm, where forcerl puts the tool.

  What forcerl needs of a model file: a site for the tool, and a chain of at least three
  named hinge or slide joints from the world to that site's body.  forcerl removes any
  actuators (it applies the joint torques itself) and sets gravity compensation and joint
  damping from the experiment's controller section.  A keyframe "home" is the posture the
  controller holds in the null space and the pose the arm starts from before the tool is
  placed; without one, qpos0.

  The reach covers the default plate scene: the shoulder is 0.30 m above the floor, the tip
  reaches 0.80 m from it, and the plate (its top 0.25 m high, 0.55 m out) and the box of tool
  starts above it lie well inside.
-->
<mujoco model="three_joint_arm">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <joint type="hinge" armature="0.02" damping="0.5"/>
    <geom type="capsule" contype="2" conaffinity="0" rgba="0.55 0.65 0.8 1"/>
    <site size="0.006" rgba="0.9 0.2 0.2 1"/>
  </default>

  <worldbody>
    <body name="pedestal">
      <geom name="pedestal" fromto="0 0 0.02 0 0 0.22" size="0.06" mass="5"/>
      <body name="turret" pos="0 0 0.30">
        <joint name="base_yaw" axis="0 0 1" range="-3.14 3.14"/>
        <geom name="turret" fromto="0 0 -0.07 0 0 0" size="0.05" mass="1.5"/>
        <body name="upper_arm">
          <joint name="shoulder_pitch" axis="0 1 0" range="-1.6 2.4"/>
          <geom name="shoulder" fromto="0 -0.05 0 0 0.05 0" size="0.045" mass="0.5"
                rgba="0.25 0.25 0.25 1"/>
          <geom name="upper_arm" fromto="0 0 0 0 0 0.40" size="0.035" mass="2.0"/>
          <body name="forearm" pos="0 0 0.40">
            <joint name="elbow_pitch" axis="0 1 0" range="-2.6 2.6"/>
            <geom name="elbow" fromto="0 -0.04 0 0 0.04 0" size="0.04" mass="0.4"
                  rgba="0.25 0.25 0.25 1"/>
            <geom name="forearm" fromto="0 0 0 0 0 0.38" size="0.025" mass="1.0"/>
            <site name="tip" pos="0 0 0.40"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <!-- the tip at (0.55, 0, 0.43), above the plate, the elbow up -->
    <key name="home" qpos="0 0.5524 1.5727"/>
  </keyframe>
</mujoco>
