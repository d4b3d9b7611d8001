<!--
  The square-ring maze of the paper (section 5.1, appendix D.2.1), shifted by +6 relative to
  the reference code so that every number of the paper holds: goals in [-3, 15]^2, the sphere's
  centre free in [-1, 13]^2 minus the inner block (1, 11)^2, starts in [-1, 1]^2.

  This file is the single source of truth for the walls: sprl_envs.maze derives the free region,
  the feasible-goal target and the picture from the geoms whose names start with "wall".
  Wall faces sit one sphere radius (0.15) beyond the free region of the centre.
-->
<mujoco model="sprl_maze">
  <compiler angle="radian"/>
  <!-- No gravity: the sphere only has the x and y slide joints. Explicit Euler is stable for the
       velocity servos (kv dt / m = 0.5 < 2) and lets a full-speed impact sink into a wall less
       than implicitfast does; either way at most about one substep's travel, 3 x 0.01 = 0.03. -->
  <option timestep="0.01" gravity="0 0 0" integrator="Euler"/>

  <custom>
    <!-- Simulator steps per env step: 10 x 0.01 s = 0.1 s, so |velocity| <= 3 moves <= 0.3. -->
    <numeric name="frame_skip" data="10"/>
  </custom>

  <default>
    <!-- condim 1: frictionless contacts, so the sphere slides along walls instead of sticking;
         solimp close to 1 keeps the resting penetration under the largest actuator force < 1e-3. -->
    <geom condim="1" solref="0.02 1" solimp="0.95 0.99 0.001" rgba="0.1 0.1 0.1 1"/>
  </default>

  <worldbody>
    <light pos="6 6 20" dir="0 0 -1"/>
    <geom name="floor" type="plane" pos="6 6 -0.15" size="9 9 0.1" contype="0" conaffinity="0"
          rgba="0.85 0.85 0.85 1"/>

    <!-- Outer walls reach the context bounds [-3, 15]^2: every goal outside the free region is
         either inside a wall or inside the inner block. Boxes: pos = centre, size = half-widths. -->
    <geom name="wall_left" type="box" pos="-2.075 6 0" size="0.925 9 0.5"/>
    <geom name="wall_right" type="box" pos="14.075 6 0" size="0.925 9 0.5"/>
    <geom name="wall_bottom" type="box" pos="6 -2.075 0" size="7.15 0.925 0.5"/>
    <geom name="wall_top" type="box" pos="6 14.075 0" size="7.15 0.925 0.5"/>
    <!-- The inner block: faces at 1.15 and 10.85, so the centre stays out of (1, 11)^2. -->
    <geom name="wall_inner" type="box" pos="6 6 0" size="4.85 4.85 0.5"/>

    <body name="ball" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <geom name="ball" type="sphere" size="0.15" mass="1" rgba="0.8 0.2 0.2 1"/>
    </body>
  </worldbody>

  <actuator>
    <!-- Velocity servos: force = kv (ctrl - qvel), ctrl clamped to +-3 (the env maps its
         normalised action in the unit disk to ctrl = 3 a). Time constant m / kv = 0.02 s. -->
    <velocity name="vx" joint="x" kv="50" ctrlrange="-3 3"/>
    <velocity name="vy" joint="y" kv="50" ctrlrange="-3 3"/>
  </actuator>
</mujoco>
