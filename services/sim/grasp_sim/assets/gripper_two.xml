<!-- Parallel two-finger gripper for the zgrasp SCARA. Attached by grasp_sim.world at the arm's
     "gripper_mount" site (origin = palm top, z up). Fingers slide along the tool x axis; joint
     q = 0 leaves a 4 mm gap between the pads, q = 0.05 opens them to 104 mm. TCP site = point
     midway between the pad centres, 13 mm above the fingertips. Class "g2_visual" renders,
     "g2_collision" / "g2_pad" collide (contype 2: with objects and table only). -->
<mujoco model="zgrasp_gripper_two">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="g2">
      <joint type="slide" range="0 0.05" damping="40" armature="0.01" solreflimit="0.004 1"/>
      <position kp="600" ctrlrange="-0.01 0.05" forcerange="-12 12"/>
      <default class="g2_visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="g2_collision">
        <geom contype="2" conaffinity="0" group="3" density="0" rgba="0.9 0.5 0.5 0.3"
              friction="1.0 0.01 0.0001"/>
      </default>
      <default class="g2_pad">
        <geom type="box" contype="2" conaffinity="0" group="3" density="0" rgba="0.9 0.3 0.3 0.5"
              condim="4" friction="1.5 0.02 0.0001" solref="0.005 1" solimp="0.95 0.99 0.001"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="g2_body" rgba="0.22 0.23 0.25 1" specular="0.4" shininess="0.5"/>
    <material name="g2_finger" rgba="0.7 0.72 0.75 1" specular="0.6" shininess="0.7"/>
    <material name="g2_pad" rgba="0.12 0.12 0.12 1" specular="0.1"/>
    <material name="g2_lens" rgba="0.05 0.05 0.08 1" specular="0.9" shininess="0.9"/>
  </asset>

  <worldbody>
    <body name="gripper" childclass="g2" gravcomp="1">
      <inertial pos="0 0 -0.015" mass="0.3" diaginertia="0.0002 0.0006 0.0007"/>
      <geom class="g2_visual" type="box" size="0.078 0.025 0.015" pos="0 0 -0.015" material="g2_body"/>
      <geom class="g2_collision" type="box" size="0.078 0.025 0.015" pos="0 0 -0.015"/>
      <!-- camera bracket and housing, 60 mm off the TCP axis along tool -y -->
      <geom class="g2_visual" type="box" size="0.01 0.02 0.004" pos="0 -0.042 -0.004" material="g2_body"/>
      <geom class="g2_visual" type="box" size="0.014 0.012 0.014" pos="0 -0.06 -0.02" material="g2_body"/>
      <geom class="g2_visual" type="cylinder" size="0.006 0.002" pos="0 -0.06 -0.035" material="g2_lens"/>
      <camera name="gripper_cam" pos="0 -0.06 -0.036" xyaxes="1 0 0 0 1 0" fovy="58"/>
      <site name="tcp" pos="0 0 -0.087" size="0.004" rgba="1 0 0 1" group="5"/>

      <body name="finger_left" pos="0 0 -0.03" gravcomp="1">
        <inertial pos="0.01 0 -0.035" mass="0.03" diaginertia="0.00001 0.00001 0.000002"/>
        <joint name="finger_left" axis="1 0 0"/>
        <geom class="g2_visual" type="box" size="0.004 0.01 0.035" pos="0.01 0 -0.035" material="g2_finger"/>
        <geom class="g2_visual" type="box" size="0.002 0.01 0.013" pos="0.004 0 -0.057" material="g2_pad"/>
        <geom class="g2_collision" type="box" size="0.004 0.01 0.035" pos="0.01 0 -0.035"/>
        <geom name="pad_left" class="g2_pad" size="0.002 0.01 0.013" pos="0.004 0 -0.057"/>
      </body>
      <body name="finger_right" pos="0 0 -0.03" gravcomp="1">
        <inertial pos="-0.01 0 -0.035" mass="0.03" diaginertia="0.00001 0.00001 0.000002"/>
        <joint name="finger_right" axis="-1 0 0"/>
        <geom class="g2_visual" type="box" size="0.004 0.01 0.035" pos="-0.01 0 -0.035" material="g2_finger"/>
        <geom class="g2_visual" type="box" size="0.002 0.01 0.013" pos="-0.004 0 -0.057" material="g2_pad"/>
        <geom class="g2_collision" type="box" size="0.004 0.01 0.035" pos="-0.01 0 -0.035"/>
        <geom name="pad_right" class="g2_pad" size="0.002 0.01 0.013" pos="-0.004 0 -0.057"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="g2" name="finger_left" joint="finger_left"/>
    <position class="g2" name="finger_right" joint="finger_right"/>
  </actuator>
</mujoco>
