<mujoco model="mecanum">
  <!--
    Four-wheel Mecanum robot (X configuration, 45 degree rollers), about 0.25 m x 0.25 m,
    footprint diagonal 0.35 m, 4.0 kg. See README.md for the wheel approximation.

    Wheel approximation: each wheel is one contact sphere (radius = wheel radius) on a ball
    joint. A velocity servo acts through a site transmission whose refsite is on the chassis;
    its torque axis (gear) is horizontal and perpendicular to the roller axis, scaled so that
    the actuator velocity equals the wheel speed of a real Mecanum wheel (rad/s about the
    axle). Rotation of the sphere about the other horizontal axis is free: that is the
    passive roller. Wheel speed targets come from fcca_mj/sim/kinematics.py (same geometry).
  -->
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.004166666666666667" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="mecanum">
      <joint damping="0.0002"/>
      <geom condim="3" friction="1.0 0.005 0.0001"/>
      <site group="4"/>
      <default class="visual">
        <geom type="cylinder" contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom group="3"/>
        <default class="wheel">
          <geom type="sphere" size="0.04" priority="1"/>
        </default>
      </default>
      <!--
        Wheel-speed servo, evaluated inside mj_step at 240 Hz: tau = kv (target - speed),
        clipped to the motor's torque limit. kv 0.2 N m s/rad, peak torque 0.4 N m at the
        wheel (12 V 37 mm gearmotor, ~1:19, current-limited driver), target speed within
        +-60 rad/s (no-load speed of that motor, ~570 rpm).
      -->
      <default class="wheel_motor">
        <velocity kv="0.2" ctrlrange="-60 60" forcerange="-0.4 0.4"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="body" rgba="0.15 0.35 0.75 1"/>
    <material name="deck" rgba="0.2 0.2 0.22 1"/>
    <material name="tire" rgba="0.08 0.08 0.08 1"/>
    <material name="roller" rgba="0.55 0.55 0.58 1"/>
    <material name="sensor" rgba="0.9 0.6 0.1 1"/>
  </asset>

  <worldbody>
    <!-- origin at the chassis centre, at wheel-axle height (0.04 m above the floor at rest) -->
    <body name="chassis" childclass="mecanum">
      <freejoint name="root"/>
      <inertial pos="0 0 0.005" mass="3.2" diaginertia="0.00696 0.01059 0.01563"/>
      <geom name="chassis" class="collision" type="box" size="0.095 0.075 0.03" pos="0 0 0.005"/>
      <geom class="visual" type="box" size="0.095 0.075 0.03" pos="0 0 0.005" material="body"/>
      <geom class="visual" type="box" size="0.11 0.085 0.004" pos="0 0 0.039" material="deck"/>
      <geom class="visual" size="0.03 0.02" pos="0.02 0 0.063" material="sensor"/>
      <!-- wheel visuals (non-spinning: the contact spheres roll in all directions) -->
      <geom class="visual" size="0.04 0.0175" pos="0.085 0.105 0" zaxis="0 1 0" material="tire"/>
      <geom class="visual" size="0.04 0.0175" pos="0.085 -0.105 0" zaxis="0 1 0" material="tire"/>
      <geom class="visual" size="0.04 0.0175" pos="-0.085 0.105 0" zaxis="0 1 0" material="tire"/>
      <geom class="visual" size="0.04 0.0175" pos="-0.085 -0.105 0" zaxis="0 1 0" material="tire"/>
      <geom class="visual" type="box" size="0.028 0.018 0.006" pos="0.085 0.105 0" euler="0 0 0.785398" material="roller"/>
      <geom class="visual" type="box" size="0.028 0.018 0.006" pos="0.085 -0.105 0" euler="0 0 -0.785398" material="roller"/>
      <geom class="visual" type="box" size="0.028 0.018 0.006" pos="-0.085 0.105 0" euler="0 0 -0.785398" material="roller"/>
      <geom class="visual" type="box" size="0.028 0.018 0.006" pos="-0.085 -0.105 0" euler="0 0 0.785398" material="roller"/>
      <!-- reference frames of the wheel servos (chassis-fixed) -->
      <site name="fl_ref" pos="0.085 0.105 0"/>
      <site name="fr_ref" pos="0.085 -0.105 0"/>
      <site name="rl_ref" pos="-0.085 0.105 0"/>
      <site name="rr_ref" pos="-0.085 -0.105 0"/>
      <site name="imu" pos="0 0 0.005"/>
      <!--
        Wheels: contact sphere r = 0.04 m on a ball joint. Isotropic inertia 1.2e-3 kg m^2 =
        wheel (1.6e-4) + gearmotor rotor reflected through the gearbox (~3e-6 x 19^2 = 1.1e-3);
        a rolling sphere has the same kinetic energy in every direction of travel as a Mecanum
        wheel whose reflected rotor inertia is that value, so the chassis' translational
        inertia is right. Joint damping 2e-4 N m s/rad: bearing and roller friction.
      -->
      <body name="fl_wheel" pos="0.085 0.105 0">
        <joint name="fl_wheel" type="ball"/>
        <geom name="fl_wheel" class="wheel"/>
        <inertial pos="0 0 0" mass="0.2" diaginertia="0.0012 0.0012 0.0012"/>
        <site name="fl_wheel"/>
      </body>
      <body name="fr_wheel" pos="0.085 -0.105 0">
        <joint name="fr_wheel" type="ball"/>
        <geom name="fr_wheel" class="wheel"/>
        <inertial pos="0 0 0" mass="0.2" diaginertia="0.0012 0.0012 0.0012"/>
        <site name="fr_wheel"/>
      </body>
      <body name="rl_wheel" pos="-0.085 0.105 0">
        <joint name="rl_wheel" type="ball"/>
        <geom name="rl_wheel" class="wheel"/>
        <inertial pos="0 0 0" mass="0.2" diaginertia="0.0012 0.0012 0.0012"/>
        <site name="rl_wheel"/>
      </body>
      <body name="rr_wheel" pos="-0.085 -0.105 0">
        <joint name="rr_wheel" type="ball"/>
        <geom name="rr_wheel" class="wheel"/>
        <inertial pos="0 0 0" mass="0.2" diaginertia="0.0012 0.0012 0.0012"/>
        <site name="rr_wheel"/>
      </body>
    </body>
  </worldbody>

  <!-- the contact spheres overlap the chassis box: never let them touch it, even if the chassis is welded -->
  <contact>
    <exclude body1="chassis" body2="fl_wheel"/>
    <exclude body1="chassis" body2="fr_wheel"/>
    <exclude body1="chassis" body2="rl_wheel"/>
    <exclude body1="chassis" body2="rr_wheel"/>
  </contact>

  <!--
    Roller axes at the contact (seen from above): FL and RR along (1, -1), FR and RL along (1, 1).
    Torque axis = horizontal, perpendicular to the roller axis, scaled to unit y component:
    FL, RR: (1, 1, 0); FR, RL: (-1, 1, 0). Actuator velocity = wheel speed about the axle.
  -->
  <actuator>
    <velocity name="fl_wheel" class="wheel_motor" site="fl_wheel" refsite="fl_ref" gear="0 0 0 1 1 0"/>
    <velocity name="fr_wheel" class="wheel_motor" site="fr_wheel" refsite="fr_ref" gear="0 0 0 -1 1 0"/>
    <velocity name="rl_wheel" class="wheel_motor" site="rl_wheel" refsite="rl_ref" gear="0 0 0 -1 1 0"/>
    <velocity name="rr_wheel" class="wheel_motor" site="rr_wheel" refsite="rr_ref" gear="0 0 0 1 1 0"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.0397 1 0 0 0  1 0 0 0  1 0 0 0  1 0 0 0  1 0 0 0"/>
  </keyframe>
</mujoco>
