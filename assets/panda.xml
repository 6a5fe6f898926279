<!--
  Franka Emika Panda arm + hand, primitive geoms only (no meshes).

  Kinematics: Franka's published modified-DH (Craig) parameters. For row i of the table
  (a_{i-1}, d_i, alpha_{i-1}) the child frame is  RotX(alpha) . TransX(a) . RotZ(q_i) . TransZ(d).
  TransZ(d) commutes with RotZ(q), so every link is a fixed body offset followed by a hinge about
  the body's own z axis at its origin:
      body pos  = (a, -d sin(alpha), d cos(alpha))        body quat = RotX(alpha)
  The hand sits 0.107 m along link7's z, rotated -pi/4 about it; the TCP site is 0.1034 m further
  along the hand z axis (0.2104 m from joint 7's frame); its z axis is the approach direction.

  Home keyframe q = [0, 0, 0, -pi/2, 0, pi/2, pi/4]  ->  TCP at (0.5545, 0, 0.5211), z down.

  Kinematic arm: nothing here collides (contype = conaffinity = 0), the fingers are fixed geoms on
  the hand (7 dofs in total), bodies carry gravcomp so an undriven arm does not sag.
  Masses follow Franka's datasheet values per link; inertias are those of the primitive geoms.
  Angles are in radians (joint ranges): a scene that <include>s this file must use radians too.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="panda">
      <joint type="hinge" axis="0 0 1" limited="true" armature="0.1" damping="1"/>
      <geom contype="0" conaffinity="0" group="1" rgba="0.95 0.95 0.95 1"/>
      <site group="3" rgba="1 0 0 1" size="0.005"/>
      <default class="panda_dark">
        <geom rgba="0.25 0.25 0.25 1"/>
      </default>
      <default class="panda_finger">
        <geom type="box" size="0.009 0.006 0.027" rgba="0.25 0.25 0.25 1" mass="0.015"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda">
      <geom name="link0_base" type="cylinder" pos="0 0 0.025" size="0.1 0.025" class="panda_dark" mass="0.3"/>
      <geom name="link0_body" type="capsule" fromto="-0.04 0 0.05 0 0 0.13" size="0.07" mass="0.33"/>

      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <joint name="joint1" limited="true" range="-2.8973 2.8973"/>
        <geom name="link1_col" type="capsule" fromto="0 0 -0.19 0 0 -0.06" size="0.065" mass="3.97"/>
        <geom name="link1_shoulder" type="cylinder" fromto="0 -0.07 0 0 0.07 0" size="0.06" mass="1.0"/>

        <body name="link2" quat="1 -1 0 0" gravcomp="1">
          <joint name="joint2" limited="true" range="-1.7628 1.7628"/>
          <geom name="link2_col" type="capsule" fromto="0 0 0 0 -0.15 0" size="0.06" mass="0.65"/>

          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0" gravcomp="1">
            <joint name="joint3" limited="true" range="-2.8973 2.8973"/>
            <geom name="link3_col" type="capsule" fromto="0 0 -0.166 0 0 -0.04" size="0.06" mass="2.43"/>
            <geom name="link3_elbow" type="capsule" fromto="0 0 0 0.0825 0 0" size="0.055" mass="0.8"/>

            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0" gravcomp="1">
              <joint name="joint4" limited="true" range="-3.0718 -0.0698"/>
              <geom name="link4_elbow" type="cylinder" fromto="0 0 -0.06 0 0 0.06" size="0.055"
                    class="panda_dark" mass="1.59"/>
              <geom name="link4_col" type="capsule" fromto="0 0 0 -0.0825 0.1 0" size="0.055" mass="2.0"/>

              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0" gravcomp="1">
                <joint name="joint5" limited="true" range="-2.8973 2.8973"/>
                <geom name="link5_col" type="capsule" fromto="0 0 -0.26 0 0 -0.06" size="0.055" mass="0.93"/>
                <geom name="link5_wrist" type="cylinder" fromto="0 -0.06 0 0 0.06 0" size="0.05" mass="0.3"/>

                <body name="link6" quat="1 1 0 0" gravcomp="1">
                  <joint name="joint6" limited="true" range="-0.0175 3.7525"/>
                  <geom name="link6_col" type="capsule" fromto="0 0 0 0.088 0 0" size="0.05" mass="1.67"/>

                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0" gravcomp="1">
                    <joint name="joint7" limited="true" range="-2.8973 2.8973"/>
                    <geom name="link7_col" type="cylinder" fromto="0 0 -0.03 0 0 0.1" size="0.045"
                          class="panda_dark" mass="0.74"/>

                    <body name="hand" pos="0 0 0.107" quat="0.9238795325112867 0 0 -0.3826834323650898"
                          gravcomp="1">
                      <geom name="hand_mount" type="cylinder" pos="0 0 0.005" size="0.04 0.005" mass="0.05"/>
                      <geom name="hand_palm" type="box" pos="0 0 0.034" size="0.022 0.1 0.024" mass="0.65"/>
                      <geom name="finger_left" class="panda_finger" pos="0 0.016 0.0854"/>
                      <geom name="finger_right" class="panda_finger" pos="0 -0.016 0.0854"/>
                      <site name="tcp" pos="0 0 0.1034"/>
                    </body>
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
    <key name="home" qpos="0 0 0 -1.5707963 0 1.5707963 0.7853982"/>
  </keyframe>
</mujoco>
