<!-- zgrasp RRP SCARA arm (shoulder, elbow, lift, wrist roll). The gripper is attached at the
     site "gripper_mount" by grasp_sim.world (one compiled model per gripper).
     Menagerie style: class "scara_visual" = render-only geoms (group 2), "scara_collision" =
     collision-only geoms (group 3, contype 2 / conaffinity 0: they touch objects and the table,
     never each other). Arm bodies use gravcomp; joints are driven by stiff position servos. -->
<mujoco model="zgrasp_scara">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="scara">
      <joint type="hinge" axis="0 0 1" armature="0.05" damping="0.5"/>
      <position dampratio="1"/>
      <default class="scara_visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="scara_collision">
        <geom contype="2" conaffinity="0" group="3" density="0" rgba="0.5 0.5 0.9 0.3"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="scara_white" rgba="0.88 0.88 0.86 1" specular="0.3" shininess="0.4"/>
    <material name="scara_dark" rgba="0.18 0.19 0.21 1" specular="0.4" shininess="0.5"/>
    <material name="scara_metal" rgba="0.62 0.64 0.67 1" specular="0.7" shininess="0.8"/>
  </asset>

  <worldbody>
    <body name="scara_base" childclass="scara">
      <geom class="scara_visual" type="cylinder" size="0.085 0.01" pos="0 0 0.01" material="scara_dark"/>
      <geom class="scara_visual" type="cylinder" size="0.07 0.295" pos="0 0 0.295" material="scara_white"/>
      <geom class="scara_collision" type="cylinder" size="0.07 0.295" pos="0 0 0.295"/>

      <body name="link1" pos="0 0 0.61" gravcomp="1">
        <inertial pos="0.15 0 0" mass="1.2" diaginertia="0.002 0.011 0.011"/>
        <joint name="shoulder" range="-2.618 2.618"/>
        <geom class="scara_visual" type="cylinder" size="0.07 0.02" material="scara_dark"/>
        <geom class="scara_visual" type="box" size="0.15 0.045 0.02" pos="0.15 0 0" material="scara_white"/>
        <geom class="scara_visual" type="cylinder" size="0.05 0.02" pos="0.3 0 0" material="scara_white"/>
        <geom class="scara_collision" type="box" size="0.2 0.05 0.02" pos="0.15 0 0"/>

        <body name="link2" pos="0.3 0 -0.04" gravcomp="1">
          <inertial pos="0.12 0 0" mass="0.8" diaginertia="0.001 0.005 0.005"/>
          <joint name="elbow" range="-2.618 2.618"/>
          <geom class="scara_visual" type="cylinder" size="0.045 0.02" material="scara_dark"/>
          <geom class="scara_visual" type="box" size="0.125 0.038 0.02" pos="0.125 0 0" material="scara_white"/>
          <geom class="scara_visual" type="cylinder" size="0.04 0.025" pos="0.25 0 0" material="scara_white"/>
          <geom class="scara_collision" type="box" size="0.17 0.045 0.025" pos="0.125 0 0"/>

          <!-- quill: ball-screw spline through the link2 end; q = 0 puts the TCP 14 mm above
               the table top (fingertips 1 mm above it), q grows upwards. -->
          <body name="quill" pos="0.25 0 -0.469" gravcomp="1">
            <inertial pos="0 0 0.25" mass="0.3" diaginertia="0.006 0.006 0.0001"/>
            <joint name="lift" type="slide" axis="0 0 1" range="0 0.436" damping="5"/>
            <geom class="scara_visual" type="cylinder" fromto="0 0 0.01 0 0 0.56" size="0.012" material="scara_metal"/>

            <body name="wrist_link" gravcomp="1">
              <inertial pos="0 0 0.006" mass="0.1" diaginertia="0.00003 0.00003 0.00004"/>
              <joint name="wrist" range="-3.14159 3.14159" damping="0.05" armature="0.005"/>
              <geom class="scara_visual" type="cylinder" size="0.03 0.006" pos="0 0 0.006" material="scara_dark"/>
              <site name="gripper_mount" pos="0 0 0" group="5"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="scara" name="shoulder" joint="shoulder" kp="8000" ctrlrange="-2.618 2.618" forcerange="-120 120"/>
    <position class="scara" name="elbow" joint="elbow" kp="4000" ctrlrange="-2.618 2.618" forcerange="-60 60"/>
    <position class="scara" name="lift" joint="lift" kp="8000" ctrlrange="0 0.436" forcerange="-200 200"/>
    <position class="scara" name="wrist" joint="wrist" kp="300" ctrlrange="-3.14159 3.14159" forcerange="-10 10"/>
  </actuator>
</mujoco>
