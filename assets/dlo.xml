<!-- The deformable linear object (DLO) of MultiAC6: a 5 x 5 cm foam bar, 1.03 m long, standing vertically.
     A tetrahedral flex grid (dim=3): 2 x 2 nodes across the section, 17 node layers along the axis
     (68 vertices, 96 tetrahedra), the paper's resolution. Young 2.5 MPa, Poisson 0.3, mass 0.2 kg,
     Rayleigh damping 0.01 s. The bottom layer is pinned (the fixed clamp); the top layer is held by the
     gripper: mjx_dlo.sim.scene re-assigns those vertices to the hand body through MjSpec (2.4 cm above the TCP).
     Variants (length, material, resolution) are made by mjx_dlo.sim.scene, which rewrites the attributes below. -->
<mujoco model="dlo">
  <worldbody>
    <flexcomp name="dlo" type="grid" dim="3" count="2 2 17" spacing="0.05 0.05 0.064375"
              pos="0.554 0 0.03" mass="0.2" radius="0.001" rgba="0.95 0.75 0.2 1">
      <elasticity young="2.5e6" poisson="0.3" damping="0.01"/>
      <edge equality="false"/>
      <contact contype="0" conaffinity="0" selfcollide="none"/>
      <pin gridrange="0 0 0 1 1 0"/>
    </flexcomp>
  </worldbody>
</mujoco>
