<mujoco model="turtlebot">
  <!--
    TurtleBot-style differential-drive obstacle (Kobuki-like base): 0.35 m across
    (radius 0.175 m), two driven wheels (radius 0.035 m, 0.23 m apart) and one rear ball
    caster, 3.3 kg. See README.md.
  -->
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.004166666666666667" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="turtlebot">
      <joint damping="0.0005"/>
      <geom condim="3" friction="1.0 0.005 0.0001"/>
      <site group="4"/>
      <default class="visual">
        <geom type="cylinder" contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom group="3"/>
        <!-- wheel contact: a sphere of the wheel radius on the wheel hinge (one clean contact point) -->
        <default class="wheel">
          <geom type="sphere" size="0.035" priority="1"/>
        </default>
        <!-- ball caster: frictionless point contact (condim 1) -->
        <default class="caster">
          <geom type="sphere" size="0.015" condim="1" priority="1"/>
        </default>
      </default>
      <default class="wheel_joint">
        <!-- armature: reflected rotor inertia of the gearmotor -->
        <joint type="hinge" axis="0 1 0" armature="0.0008" damping="0.0005"/>
      </default>
      <!--
        Wheel-speed servo, evaluated inside mj_step at 240 Hz: tau = kv (target - speed),
        clipped to the motor's torque limit: kv 0.15 N m s/rad, peak 0.5 N m, +-50 rad/s.
      -->
      <default class="wheel_motor">
        <velocity kv="0.15" ctrlrange="-50 50" forcerange="-0.5 0.5"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="base" rgba="0.12 0.12 0.13 1"/>
    <material name="plate" rgba="0.75 0.75 0.72 1"/>
    <material name="post" rgba="0.6 0.6 0.62 1"/>
    <material name="tire" rgba="0.05 0.05 0.05 1"/>
    <material name="hub" rgba="0.7 0.7 0.7 1"/>
    <material name="stripe" rgba="0.85 0.15 0.1 1"/>
  </asset>

  <worldbody>
    <!-- origin at the base centre, at wheel-axle height (0.035 m above the floor at rest) -->
    <body name="base" childclass="turtlebot">
      <freejoint name="root"/>
      <inertial pos="-0.05 0 0.01" mass="3.0" diaginertia="0.0255 0.0255 0.0459"/>
      <geom name="base" class="collision" type="cylinder" size="0.175 0.04" pos="0 0 0.02"/>
      <geom name="caster" class="caster" pos="-0.13 0 -0.02"/>
      <geom class="visual" size="0.175 0.04" pos="0 0 0.02" material="base"/>
      <geom class="visual" type="box" size="0.02 0.06 0.002" pos="0.15 0 0.061" material="stripe"/>
      <geom class="visual" size="0.17 0.004" pos="0 0 0.12" material="plate"/>
      <geom class="visual" size="0.17 0.004" pos="0 0 0.2" material="plate"/>
      <geom class="visual" size="0.008 0.07" pos="0.09 0.09 0.13" material="post"/>
      <geom class="visual" size="0.008 0.07" pos="0.09 -0.09 0.13" material="post"/>
      <geom class="visual" size="0.008 0.07" pos="-0.09 0.09 0.13" material="post"/>
      <geom class="visual" size="0.008 0.07" pos="-0.09 -0.09 0.13" material="post"/>
      <geom class="visual" type="sphere" size="0.015" pos="-0.13 0 -0.02" material="hub"/>
      <body name="left_wheel" pos="0 0.115 0">
        <joint name="left_wheel" class="wheel_joint"/>
        <inertial pos="0 0 0" mass="0.15" diaginertia="0.00006 0.0001 0.00006"/>
        <geom name="left_wheel" class="wheel"/>
        <geom class="visual" size="0.035 0.0105" zaxis="0 1 0" material="tire"/>
        <geom class="visual" type="box" size="0.02 0.011 0.004" material="hub"/>
      </body>
      <body name="right_wheel" pos="0 -0.115 0">
        <joint name="right_wheel" class="wheel_joint"/>
        <inertial pos="0 0 0" mass="0.15" diaginertia="0.00006 0.0001 0.00006"/>
        <geom name="right_wheel" class="wheel"/>
        <geom class="visual" size="0.035 0.0105" zaxis="0 1 0" material="tire"/>
        <geom class="visual" type="box" size="0.02 0.011 0.004" material="hub"/>
      </body>
    </body>
  </worldbody>

  <!-- the wheels sit in wheel wells of the base cylinder: never let them touch it -->
  <contact>
    <exclude body1="base" body2="left_wheel"/>
    <exclude body1="base" body2="right_wheel"/>
  </contact>

  <actuator>
    <velocity name="left_wheel" class="wheel_motor" joint="left_wheel"/>
    <velocity name="right_wheel" class="wheel_motor" joint="right_wheel"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.0347 1 0 0 0  0 0"/>
  </keyframe>
</mujoco>
