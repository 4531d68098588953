<!--
  Crazyflie 2.x-class quadrotor (X configuration, body x forward, y left, z up).
  Every parameter and its source: README.md in this folder.

  Rotors (seen from above, spin as on the Crazyflie 2.x):
    thrust1 front-right (+x, -y) clockwise          -> reaction torque +z, gear yaw +k
    thrust2 back-right  (-x, -y) counter-clockwise  -> reaction torque -z, gear yaw -k
    thrust3 back-left   (-x, +y) clockwise          -> reaction torque +z, gear yaw +k
    thrust4 front-left  (+x, +y) counter-clockwise  -> reaction torque -z, gear yaw -k
  Diagonal rotors share a spin direction, so a pure yaw command (1 and 3 up, 2 and 4 down)
  has zero roll and pitch moment.
-->
<mujoco model="quadrotor">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -9.81" integrator="Euler"/>

  <default>
    <default class="quadrotor">
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom contype="1" conaffinity="1" group="3" density="0" rgba="0.8 0.3 0.3 0.3"/>
      </default>
      <default class="motor">
        <general ctrlrange="0 0.15" dyntype="filterexact" dynprm="0.03" gaintype="fixed"
                 gainprm="1" biastype="none"/>
      </default>
      <site group="5" size="0.003"/>
    </default>
  </default>

  <worldbody>
    <body name="cf2" pos="0 0 0.1" childclass="quadrotor">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="0.027" diaginertia="1.657e-5 1.666e-5 2.926e-5"/>

      <!-- visual geometry -->
      <geom name="visual_pcb" class="visual" type="box" size="0.016 0.016 0.004"
            rgba="0.15 0.15 0.15 1"/>
      <geom name="visual_battery" class="visual" type="box" pos="0 0 -0.007"
            size="0.012 0.008 0.003" rgba="0.9 0.9 0.9 1"/>
      <geom name="visual_arm1" class="visual" type="capsule" size="0.0025"
            fromto="0.012 -0.012 0 0.0325 -0.0325 0" rgba="0.2 0.2 0.2 1"/>
      <geom name="visual_arm2" class="visual" type="capsule" size="0.0025"
            fromto="-0.012 -0.012 0 -0.0325 -0.0325 0" rgba="0.2 0.2 0.2 1"/>
      <geom name="visual_arm3" class="visual" type="capsule" size="0.0025"
            fromto="-0.012 0.012 0 -0.0325 0.0325 0" rgba="0.2 0.2 0.2 1"/>
      <geom name="visual_arm4" class="visual" type="capsule" size="0.0025"
            fromto="0.012 0.012 0 0.0325 0.0325 0" rgba="0.2 0.2 0.2 1"/>
      <geom name="visual_prop1" class="visual" type="cylinder" pos="0.0325 -0.0325 0.006"
            size="0.023 0.001" rgba="0.9 0.2 0.2 0.5"/>
      <geom name="visual_prop2" class="visual" type="cylinder" pos="-0.0325 -0.0325 0.006"
            size="0.023 0.001" rgba="0.2 0.2 0.9 0.5"/>
      <geom name="visual_prop3" class="visual" type="cylinder" pos="-0.0325 0.0325 0.006"
            size="0.023 0.001" rgba="0.2 0.2 0.9 0.5"/>
      <geom name="visual_prop4" class="visual" type="cylinder" pos="0.0325 0.0325 0.006"
            size="0.023 0.001" rgba="0.9 0.2 0.2 0.5"/>

      <!-- collision geometry: hull and one disc per propeller; horizontal extent
           0.046 m (arm) + 0.023 m (propeller radius) = 0.069 m = agent radius r -->
      <geom name="collision_hull" class="collision" type="box" size="0.016 0.016 0.008"/>
      <geom name="collision_prop1" class="collision" type="cylinder" pos="0.0325 -0.0325 0.004"
            size="0.023 0.004"/>
      <geom name="collision_prop2" class="collision" type="cylinder" pos="-0.0325 -0.0325 0.004"
            size="0.023 0.004"/>
      <geom name="collision_prop3" class="collision" type="cylinder" pos="-0.0325 0.0325 0.004"
            size="0.023 0.004"/>
      <geom name="collision_prop4" class="collision" type="cylinder" pos="0.0325 0.0325 0.004"
            size="0.023 0.004"/>

      <site name="imu" pos="0 0 0"/>
      <site name="thrust1" pos="0.0325 -0.0325 0"/>
      <site name="thrust2" pos="-0.0325 -0.0325 0"/>
      <site name="thrust3" pos="-0.0325 0.0325 0"/>
      <site name="thrust4" pos="0.0325 0.0325 0"/>
    </body>
  </worldbody>

  <actuator>
    <general name="motor1" class="motor" site="thrust1" gear="0 0 1 0 0 0.006"/>
    <general name="motor2" class="motor" site="thrust2" gear="0 0 1 0 0 -0.006"/>
    <general name="motor3" class="motor" site="thrust3" gear="0 0 1 0 0 0.006"/>
    <general name="motor4" class="motor" site="thrust4" gear="0 0 1 0 0 -0.006"/>
  </actuator>

  <sensor>
    <gyro name="gyro" site="imu"/>
    <accelerometer name="accelerometer" site="imu"/>
    <framequat name="orientation" objtype="site" objname="imu"/>
  </sensor>

  <keyframe>
    <!-- hover: level at 0.1 m, at rest, every rotor at m g / 4 = 0.027 * 9.81 / 4 N -->
    <key name="hover" qpos="0 0 0.1 1 0 0 0" qvel="0 0 0 0 0 0"
         ctrl="0.0662175 0.0662175 0.0662175 0.0662175"
         act="0.0662175 0.0662175 0.0662175 0.0662175"/>
  </keyframe>
</mujoco>
