<!--
  The Franka Emika Panda arm without its hand, torque-controlled, as capsules.

  Kinematics, inertials, joint ranges, rotor armature, joint damping and the keyframe "home"
  are those of MuJoCo Menagerie's franka_emika_panda/panda_nohand.xml (Apache-2.0), whose
  body offsets are Franka's published kinematics (the modified Denavit-Hartenberg table of
  Franka's documentation: d1 0.333, d3 0.316, a4 0.0825, a5 -0.0825, d5 0.384, a7 0.088,
  flange d 0.107 m).  The shapes are forcerl's own: each link is one to three capsules along
  its bones and joint housings (the meshes are not shipped).

  Collision: every link geom has contype 2 and conaffinity 0, so no two links ever touch; a
  scene geom collides with a link only where it opts in (conaffinity with bit 2 set).  The
  tool's own geom is the scene's (forcerl_cli/sim/spatial_scene.py adds it at the site
  "tool").  There are no actuators: forcerl applies the joint torques itself.

  Sites: "flange" is Franka's flange frame (link7, 0.107 m along its z); "tool" is a tool tip
  0.1 m beyond the flange along the flange's z, where a peg held by the arm would end.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="panda">
      <joint type="hinge" axis="0 0 1" limited="true" range="-2.8973 2.8973"
             armature="0.1" damping="1"/>
      <geom type="capsule" contype="2" conaffinity="0" group="1" rgba="0.92 0.93 0.93 1"/>
      <default class="housing">
        <geom rgba="0.25 0.25 0.25 1"/>
      </default>
      <site size="0.005" group="4" rgba="0.9 0.2 0.2 0.6"/>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda">
      <inertial mass="0.629769" pos="-0.041018 -0.00014 0.049974"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-7 0.00015 8.2299e-6"/>
      <geom name="link0_column" fromto="0 0 0.03 0 0 0.13" size="0.075"/>
      <geom name="link0_back" class="housing" fromto="-0.11 0 0.04 -0.02 0 0.04" size="0.045"/>
      <body name="link1" pos="0 0 0.333">
        <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1"/>
        <geom name="link1_column" fromto="0 0 -0.19 0 0 -0.05" size="0.065"/>
        <body name="link2" quat="1 -1 0 0">
          <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_housing" class="housing" fromto="0 0 -0.06 0 0 0.06" size="0.065"/>
          <geom name="link2_bone" fromto="0 0 0 0 -0.17 0" size="0.06"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <inertial mass="3.228604" pos="0.027518 0.039252 -0.066502"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3"/>
            <geom name="link3_bone" fromto="0 0 -0.146 0 0 -0.02" size="0.06"/>
            <geom name="link3_elbow" fromto="0 0 -0.02 0.0825 0 -0.02" size="0.055"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial mass="3.587895" pos="-0.05317 0.104419 0.027454"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_housing" class="housing" fromto="0 0 -0.055 0 0 0.055"
                    size="0.055"/>
              <geom name="link4_bone" fromto="0 0 0.02 -0.0825 0.074 0.02" size="0.055"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial mass="1.225946" pos="-0.011953 0.041065 -0.038437"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5"/>
                <geom name="link5_lower" fromto="0 0 -0.31 0 0 -0.2" size="0.06"/>
                <geom name="link5_upper" fromto="0 0.06 -0.2 0 0.03 -0.03" size="0.035"/>
                <body name="link6" quat="1 1 0 0">
                  <inertial mass="1.666555" pos="0.060149 -0.014117 -0.010517"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_housing" class="housing" fromto="0 0 -0.06 0 0 0.01"
                        size="0.055"/>
                  <geom name="link6_bone" fromto="0 0 -0.01 0.088 0 -0.01" size="0.05"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial mass="0.735522" pos="0.010517 -0.004252 0.061597"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7"/>
                    <geom name="link7_body" fromto="0 0 0.0 0 0 0.065" size="0.042"/>
                    <geom name="tool_shank" class="housing" fromto="0 0 0.107 0 0 0.197"
                          size="0.006" contype="0" conaffinity="0"/>
                    <site name="flange" pos="0 0 0.107"/>
                    <site name="tool" pos="0 0 0.207"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0 0 0 -1.57079 0 1.57079 -0.7853"/>
  </keyframe>
</mujoco>
