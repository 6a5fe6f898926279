<!-- The MultiAC6 scene: a Franka Panda holding the top of a clamped foam bar (see panda.xml, dlo.xml).
     Open it in MuJoCo's viewer as is; mjx_dlo.sim.scene compiles it through MjSpec, with variants of the bar,
     and re-assigns the bar's top layer to the hand so that the gripper holds it rigidly. -->
<mujoco model="multiac6">
  <compiler angle="radian" autolimits="true"/>
  <!-- discrete: the only implicit integrator that accepts flex elasticity in MuJoCo 4.0. The smooth
       acceleration is solved iteratively: iterations/tolerance are set so MuJoCo reports no warning. -->
  <option timestep="0.005" integrator="discrete" solver="Newton" iterations="2000" tolerance="1e-12"
          gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.7 0.72 0.75"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="6 6" reflectance="0.05"/>
  </asset>
  <include file="panda.xml"/>
  <include file="dlo.xml"/>
  <worldbody>
    <light name="key" pos="1.2 -1.0 2.5" dir="-0.4 0.35 -1" diffuse="0.7 0.7 0.7"/>
    <light name="fill" pos="-1.0 1.0 2.0" dir="0.4 -0.4 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <!-- The floor sits below the clamp of the longest bar variant (bottom at z = -0.655 m). -->
    <geom name="floor" type="plane" size="3 3 0.05" pos="0 0 -0.7" material="floor"
          contype="0" conaffinity="0"/>
    <!-- The clamp holding the bottom of the bar (visual only). -->
    <geom name="clamp" type="box" size="0.045 0.045 0.02" pos="0.554 0 -0.505" rgba="0.3 0.3 0.35 1"
          contype="0" conaffinity="0"/>
    <!-- front looks along -x (world +y to the right), side along +y; both frame the arm and the bar over the
         whole TCP workspace (|y| <= 0.5 m). -->
    <camera name="front" pos="2.55 0 0.35" xyaxes="0 1 0 -0.1 0 1" fovy="45"/>
    <camera name="side" pos="0.35 -2.1 0.35" xyaxes="1 0 0 0 0.1 1" fovy="45"/>
  </worldbody>
</mujoco>
