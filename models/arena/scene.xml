<mujoco model="arena">
  <!--
    20 m x 20 m arena (x, y in [-10, 10]) for fcca-mj. Robots and obstacles are attached
    to this scene by fcca_mj/sim/wheeled.py with mujoco.MjSpec. Physics at 240 Hz.
  -->
  <compiler angle="radian" autolimits="true"/>

  <!-- elliptic friction cones with impratio 10: stiff, creep-free friction for the wheel contacts -->
  <option timestep="0.004166666666666667" integrator="implicitfast" gravity="0 0 -9.81" cone="elliptic"
    impratio="10"/>

  <visual>
    <headlight diffuse="0.5 0.5 0.5" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <rgba haze="0.15 0.25 0.35 1"/>
    <global azimuth="120" elevation="-30" offwidth="1280" offheight="720"/>
    <map znear="0.01" zfar="100"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="grid" builtin="checker" mark="edge" rgb1="0.22 0.25 0.28" rgb2="0.16 0.18 0.2"
      markrgb="0.6 0.6 0.6" width="300" height="300"/>
    <material name="floor" texture="grid" texuniform="true" texrepeat="1 1" reflectance="0.1"/>
    <material name="wall" rgba="0.6 0.6 0.65 1"/>
  </asset>

  <worldbody>
    <!-- no shadows: a shadow map over 20 m x 20 m gives acne at robot scale -->
    <light name="sun" pos="0 0 20" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <light name="fill" pos="-8 -8 10" dir="1 1 -1" directional="true" diffuse="0.25 0.25 0.25" castshadow="false"/>
    <!-- the floor: a 20 m x 20 m plane (size = half extents); friction 1 for rubber on a hard floor -->
    <geom name="floor" type="plane" size="10 10 0.05" material="floor" friction="1.0 0.005 0.0001"
      condim="3" group="0"/>
    <!-- arena border (visual only: the scenario keeps agents inside) -->
    <geom name="border_n" type="box" size="10.05 0.05 0.05" pos="0 10.05 0.05" material="wall"
      contype="0" conaffinity="0" group="2"/>
    <geom name="border_s" type="box" size="10.05 0.05 0.05" pos="0 -10.05 0.05" material="wall"
      contype="0" conaffinity="0" group="2"/>
    <geom name="border_e" type="box" size="0.05 10.05 0.05" pos="10.05 0 0.05" material="wall"
      contype="0" conaffinity="0" group="2"/>
    <geom name="border_w" type="box" size="0.05 10.05 0.05" pos="-10.05 0 0.05" material="wall"
      contype="0" conaffinity="0" group="2"/>
    <!-- cameras: straight down over the whole arena, and a perspective view from the start corner -->
    <camera name="top" pos="0 0 27" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <camera name="perspective" pos="-13 -13 9" xyaxes="0.7071 -0.7071 0 0.3 0.3 0.905" fovy="50"/>
  </worldbody>
</mujoco>
