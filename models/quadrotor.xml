<!--
  The course quadcopter ("Controlling a quadcopter with MPC"), written in the MuJoCo Menagerie
  style. This file is the single source of truth for the vehicle: quadsim reads mass, inertia,
  rotor positions, thrust/yaw gears, control limits and gravity from the compiled model.

  Units are the course's (they are not physically plausible; keep them):
    mass 8, inertia diag(10, 10, 15), arm 0.2, thrust 28 per unit control, yaw moment 11.
  Rotors 1 and 3 produce a +z reaction moment, rotors 2 and 4 a -z one.
-->
<mujoco model="course_quadrotor">
  <compiler angle="radian" autolimits="true"/>

  <!-- RK4 at 5 ms: 40 steps per 0.2 s control period; no air (density/viscosity zero) because
       the course model has no drag. -->
  <option timestep="0.005" integrator="RK4" gravity="0 0 -9.81" density="0" viscosity="0"/>

  <visual>
    <global offwidth="1920" offheight="1080"/>
  </visual>

  <default>
    <default class="quad">
      <default class="visual">
        <geom group="2" type="mesh" contype="0" conaffinity="0" density="0"/>
      </default>
      <default class="collision">
        <geom group="3" type="box" density="0"/>
      </default>
      <default class="rotor">
        <!-- ctrl is the thrust command of one rotor (course units, 0..1.5). -->
        <motor ctrlrange="0 1.5"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="body" rgba="0.15 0.17 0.2 1"/>
    <material name="arm" rgba="0.3 0.3 0.32 1"/>
    <material name="rotor_ccw" rgba="0.85 0.3 0.1 0.8"/>
    <material name="rotor_cw" rgba="0.1 0.45 0.85 0.8"/>
  </asset>

  <worldbody>
    <body name="quad" pos="0 0 0" childclass="quad">
      <freejoint name="root"/>
      <!-- Explicit inertial at the body origin with the course's principal axes: the free joint's
           linear velocity is then the centre-of-mass velocity, as in the analytic model. -->
      <inertial pos="0 0 0" mass="8" diaginertia="10 10 15"/>

      <!-- Visual geometry (no contacts, no mass). -->
      <geom class="visual" type="box" size="0.06 0.06 0.025" material="body"/>
      <geom class="visual" type="capsule" fromto="-0.2 0 0 0.2 0 0" size="0.012" material="arm"/>
      <geom class="visual" type="capsule" fromto="0 -0.2 0 0 0.2 0" size="0.012" material="arm"/>
      <geom class="visual" type="cylinder" pos="0.2 0 0.02" size="0.08 0.004" material="rotor_ccw"/>
      <geom class="visual" type="cylinder" pos="0 0.2 0.02" size="0.08 0.004" material="rotor_cw"/>
      <geom class="visual" type="cylinder" pos="-0.2 0 0.02" size="0.08 0.004" material="rotor_ccw"/>
      <geom class="visual" type="cylinder" pos="0 -0.2 0.02" size="0.08 0.004" material="rotor_cw"/>
      <geom class="visual" type="sphere" pos="0.09 0 0.02" size="0.015" rgba="0.9 0.9 0.2 1"/>

      <!-- Collision geometry: one box around arms and rotors. -->
      <geom class="collision" name="hull" size="0.28 0.28 0.04"/>

      <site name="imu" pos="0 0 0"/>
      <!-- Rotor i sits at the course's position; its thrust acts along the site's +z. -->
      <site name="thrust1" pos="0.2 0 0"/>
      <site name="thrust2" pos="0 0.2 0"/>
      <site name="thrust3" pos="-0.2 0 0"/>
      <site name="thrust4" pos="0 -0.2 0"/>

      <camera name="chase" mode="trackcom" pos="-1.6 -1.6 1.1" xyaxes="0.707 -0.707 0 0.35 0.35 0.87"/>
    </body>
  </worldbody>

  <actuator>
    <!-- gear = (force x, y, z, torque x, y, z) in the site frame per unit ctrl:
         thrust kF = 28 along z, yaw reaction +-kM = 11 with the course's signs. -->
    <motor class="rotor" name="rotor1" site="thrust1" gear="0 0 28 0 0 11"/>
    <motor class="rotor" name="rotor2" site="thrust2" gear="0 0 28 0 0 -11"/>
    <motor class="rotor" name="rotor3" site="thrust3" gear="0 0 28 0 0 11"/>
    <motor class="rotor" name="rotor4" site="thrust4" gear="0 0 28 0 0 -11"/>
  </actuator>

  <sensor>
    <gyro name="body_gyro" site="imu"/>
    <accelerometer name="body_linacc" site="imu"/>
    <framequat name="body_quat" objtype="site" objname="imu"/>
  </sensor>

  <keyframe>
    <!-- m g / (4 kF) = 8 * 9.81 / 112 = 0.70071 per rotor. -->
    <key name="hover" qpos="0 0 0 1 0 0 0" ctrl="0.70071 0.70071 0.70071 0.70071"/>
  </keyframe>
</mujoco>
