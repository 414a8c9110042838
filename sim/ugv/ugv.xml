<!--
  Four-wheeled off-road UGV (robot only; the scene is built around it by sim/world/build.py).
  Size and mass of a mid-size electric off-road platform: 4.0 m x 1.9 m body, 2.8 m wheelbase, 1.7 m track,
  0.42 m wheel radius, ~1.9 t. Each wheel sits on a sprung slide joint (suspension), the front wheels on
  steering hinges (Ackermann geometry is applied by sim/ugv/drive.py), all four wheels are driven.
  Collision wheels are spheres (robust on height fields); visual wheels are cylinders.
  Every name used by code is in sim/ugv/constants.py.
-->
<mujoco model="ugv">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0025" integrator="implicitfast" cone="elliptic" impratio="5"/>

  <default>
    <default class="ugv">
      <!-- vehicle geoms collide with the world (conaffinity 1 there) but never with each other -->
      <geom contype="1" conaffinity="0" friction="1.0 0.02 0.002" group="0"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" mass="0" group="0"/>
      </default>
      <default class="tyre">
        <geom type="sphere" size="0.42" mass="40" group="3" solref="0.01 1" solimp="0.95 0.99 0.002"
              priority="1" friction="1.0 0.02 0.002"/>
      </default>
      <default class="suspension">
        <!-- ~475 kg per corner: k = 60 kN/m gives 1.8 Hz body bounce; damping ~0.35 critical -->
        <joint type="slide" axis="0 0 1" range="-0.14 0.14" stiffness="60000" springref="-0.078"
               damping="3800" armature="5"/>
      </default>
      <default class="steer">
        <joint type="hinge" axis="0 0 1" range="-0.61 0.61" damping="300" armature="2"/>
      </default>
      <default class="spin">
        <joint type="hinge" axis="0 1 0" damping="2" armature="0.5"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="ugv_body" rgba="0.32 0.36 0.24 1" specular="0.3" shininess="0.4"/>
    <material name="ugv_dark" rgba="0.08 0.08 0.08 1" specular="0.1"/>
    <material name="ugv_glass" rgba="0.1 0.15 0.2 1" specular="0.8" shininess="0.9"/>
  </asset>

  <worldbody>
    <body name="base" childclass="ugv">
      <freejoint name="base_free"/>
      <!-- chassis: ground clearance 0.45 m, roof 1.45 m -->
      <geom name="chassis" type="box" size="2.0 0.95 0.42" pos="0 0 0.87" mass="1700" material="ugv_body"/>
      <geom class="visual" type="box" size="0.7 0.85 0.2" pos="0.1 0 1.45" material="ugv_glass"/>
      <geom class="visual" type="cylinder" size="0.05 0.12" pos="0.3 0 1.68" material="ugv_dark"/>
      <geom class="visual" type="box" size="0.06 0.8 0.06" pos="0.95 0 1.6" material="ugv_dark"/>
      <site name="imu" pos="0 0 0.8" size="0.05" group="5"/>
      <site name="lidar" pos="0.3 0 1.9" size="0.06" group="5"/>
      <site name="gnss_antenna" pos="-1.0 0 1.6" size="0.05" group="5"/>

      <!-- cameras (MuJoCo axes: look along -z, y up); build.py sets pose and fovy from sensors.camera -->
      <camera name="rgb_front" pos="1.0 0 1.7"/>
      <camera name="rgb_left" pos="0.3 0.9 1.7"/>
      <camera name="rgb_right" pos="0.3 -0.9 1.7"/>
      <camera name="ir_front" pos="1.0 0 1.7"/>
      <camera name="ir_left" pos="0.3 0.9 1.7"/>
      <camera name="ir_right" pos="0.3 -0.9 1.7"/>

      <!-- lights, active only at night (build.py switches them) -->
      <light name="headlight_left" pos="2.02 0.7 0.95" dir="1 0 -0.12" cutoff="38" exponent="6"
             diffuse="1.3 1.25 1.1" ambient="0 0 0" specular="0.1 0.1 0.1" attenuation="1 0 0.006"
             castshadow="false" active="false"/>
      <light name="headlight_right" pos="2.02 -0.7 0.95" dir="1 0 -0.12" cutoff="38" exponent="6"
             diffuse="1.3 1.25 1.1" ambient="0 0 0" specular="0.1 0.1 0.1" attenuation="1 0 0.006"
             castshadow="false" active="false"/>
      <light name="worklight_left" pos="0.3 0.96 1.45" dir="-0.3 1 -0.35" cutoff="50" exponent="4"
             diffuse="1.0 1.0 0.95" ambient="0 0 0" specular="0.1 0.1 0.1" attenuation="1 0 0.012"
             castshadow="false" active="false"/>
      <light name="worklight_right" pos="0.3 -0.96 1.45" dir="-0.3 -1 -0.35" cutoff="50" exponent="4"
             diffuse="1.0 1.0 0.95" ambient="0 0 0" specular="0.1 0.1 0.1" attenuation="1 0 0.012"
             castshadow="false" active="false"/>

      <!-- wheels: suspension body at the hub's nominal position -->
      <body name="susp_fl" pos="1.4 0.85 0.42">
        <joint name="susp_fl" class="suspension"/>
        <inertial pos="0 0 0" mass="15" diaginertia="0.5 0.5 0.5"/>
        <body name="knuckle_fl">
          <joint name="steer_fl" class="steer"/>
          <inertial pos="0 0 0" mass="5" diaginertia="0.2 0.2 0.2"/>
          <body name="wheel_fl">
            <joint name="spin_fl" class="spin"/>
            <geom name="tyre_fl" class="tyre"/>
            <geom class="visual" type="cylinder" size="0.42 0.14" zaxis="0 1 0" material="ugv_dark"/>
          </body>
        </body>
      </body>
      <body name="susp_fr" pos="1.4 -0.85 0.42">
        <joint name="susp_fr" class="suspension"/>
        <inertial pos="0 0 0" mass="15" diaginertia="0.5 0.5 0.5"/>
        <body name="knuckle_fr">
          <joint name="steer_fr" class="steer"/>
          <inertial pos="0 0 0" mass="5" diaginertia="0.2 0.2 0.2"/>
          <body name="wheel_fr">
            <joint name="spin_fr" class="spin"/>
            <geom name="tyre_fr" class="tyre"/>
            <geom class="visual" type="cylinder" size="0.42 0.14" zaxis="0 1 0" material="ugv_dark"/>
          </body>
        </body>
      </body>
      <body name="susp_rl" pos="-1.4 0.85 0.42">
        <joint name="susp_rl" class="suspension"/>
        <inertial pos="0 0 0" mass="20" diaginertia="0.5 0.5 0.5"/>
        <body name="wheel_rl">
          <joint name="spin_rl" class="spin"/>
          <geom name="tyre_rl" class="tyre"/>
          <geom class="visual" type="cylinder" size="0.42 0.14" zaxis="0 1 0" material="ugv_dark"/>
        </body>
      </body>
      <body name="susp_rr" pos="-1.4 -0.85 0.42">
        <joint name="susp_rr" class="suspension"/>
        <inertial pos="0 0 0" mass="20" diaginertia="0.5 0.5 0.5"/>
        <body name="wheel_rr">
          <joint name="spin_rr" class="spin"/>
          <geom name="tyre_rr" class="tyre"/>
          <geom class="visual" type="cylinder" size="0.42 0.14" zaxis="0 1 0" material="ugv_dark"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- steering: stiff position servos on the knuckles (ctrl = wheel angle, rad) -->
    <position name="steer_fl" joint="steer_fl" kp="30000" kv="800" ctrlrange="-0.61 0.61" forcerange="-6000 6000"/>
    <position name="steer_fr" joint="steer_fr" kp="30000" kv="800" ctrlrange="-0.61 0.61" forcerange="-6000 6000"/>
    <!-- drive: wheel-speed servos (ctrl = wheel angular velocity, rad/s), 1.4 kNm peak torque per wheel -->
    <velocity name="drive_fl" joint="spin_fl" kv="1500" ctrlrange="-60 60" forcerange="-1400 1400"/>
    <velocity name="drive_fr" joint="spin_fr" kv="1500" ctrlrange="-60 60" forcerange="-1400 1400"/>
    <velocity name="drive_rl" joint="spin_rl" kv="1500" ctrlrange="-60 60" forcerange="-1400 1400"/>
    <velocity name="drive_rr" joint="spin_rr" kv="1500" ctrlrange="-60 60" forcerange="-1400 1400"/>
  </actuator>
</mujoco>
