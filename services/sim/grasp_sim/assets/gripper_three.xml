<!-- Three-finger gripper (fingers at 90, 210 and 330 deg in the tool frame, each closing
     radially on the tool axis) for the zgrasp SCARA. Attached at "gripper_mount" (palm top).
     Joint q = 0 puts each pad face 8 mm from the axis, q = 0.044 at 52 mm (104 mm "opening" =
     2 x radius). TCP site midway up the pads, 13 mm above the fingertips. Generated layout;
     classes as in gripper_two.xml. -->
<mujoco model="zgrasp_gripper_three">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="g3">
      <joint type="slide" range="0 0.044" damping="40" armature="0.01" solreflimit="0.004 1"/>
      <position kp="600" ctrlrange="-0.01 0.044" forcerange="-12 12"/>
      <default class="g3_visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="g3_collision">
        <geom contype="2" conaffinity="0" group="3" density="0" rgba="0.9 0.5 0.5 0.3"
              friction="1.0 0.01 0.0001"/>
      </default>
      <default class="g3_pad">
        <geom type="box" contype="2" conaffinity="0" group="3" density="0" rgba="0.9 0.3 0.3 0.5"
              condim="4" friction="1.5 0.02 0.0001" solref="0.005 1" solimp="0.95 0.99 0.001"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="g3_body" rgba="0.22 0.23 0.25 1" specular="0.4" shininess="0.5"/>
    <material name="g3_finger" rgba="0.7 0.72 0.75 1" specular="0.6" shininess="0.7"/>
    <material name="g3_pad" rgba="0.12 0.12 0.12 1" specular="0.1"/>
    <material name="g3_lens" rgba="0.05 0.05 0.08 1" specular="0.9" shininess="0.9"/>
  </asset>

  <worldbody>
    <body name="gripper" childclass="g3" gravcomp="1">
      <inertial pos="0 0 -0.015" mass="0.3" diaginertia="0.0004 0.0004 0.0007"/>
      <geom class="g3_visual" type="cylinder" size="0.07 0.015" pos="0 0 -0.015" material="g3_body"/>
      <geom class="g3_collision" type="cylinder" size="0.07 0.015" pos="0 0 -0.015"/>
      <!-- camera housing, 60 mm off the TCP axis along tool -y (between fingers 1 and 2) -->
      <geom class="g3_visual" type="box" size="0.014 0.012 0.003" pos="0 -0.06 -0.033" material="g3_body"/>
      <geom class="g3_visual" type="cylinder" size="0.006 0.002" pos="0 -0.06 -0.035" material="g3_lens"/>
      <camera name="gripper_cam" pos="0 -0.06 -0.036" xyaxes="1 0 0 0 1 0" fovy="58"/>
      <site name="tcp" pos="0 0 -0.087" size="0.004" rgba="1 0 0 1" group="5"/>

      <body name="finger0" pos="0 0 -0.03" quat="0.707106781 0 0 0.707106781" gravcomp="1">
        <inertial pos="0.016 0 -0.035" mass="0.03" diaginertia="0.00001 0.00001 0.000002"/>
        <joint name="finger0" axis="1 0 0"/>
        <geom class="g3_visual" type="box" size="0.004 0.009 0.035" pos="0.016 0 -0.035" material="g3_finger"/>
        <geom class="g3_visual" type="box" size="0.002 0.009 0.013" pos="0.010 0 -0.057" material="g3_pad"/>
        <geom class="g3_collision" type="box" size="0.004 0.009 0.035" pos="0.016 0 -0.035"/>
        <geom name="pad0" class="g3_pad" size="0.002 0.009 0.013" pos="0.010 0 -0.057"/>
      </body>
      <body name="finger1" pos="0 0 -0.03" quat="-0.258819045 0 0 0.965925826" gravcomp="1">
        <inertial pos="0.016 0 -0.035" mass="0.03" diaginertia="0.00001 0.00001 0.000002"/>
        <joint name="finger1" axis="1 0 0"/>
        <geom class="g3_visual" type="box" size="0.004 0.009 0.035" pos="0.016 0 -0.035" material="g3_finger"/>
        <geom class="g3_visual" type="box" size="0.002 0.009 0.013" pos="0.010 0 -0.057" material="g3_pad"/>
        <geom class="g3_collision" type="box" size="0.004 0.009 0.035" pos="0.016 0 -0.035"/>
        <geom name="pad1" class="g3_pad" size="0.002 0.009 0.013" pos="0.010 0 -0.057"/>
      </body>
      <body name="finger2" pos="0 0 -0.03" quat="-0.965925826 0 0 0.258819045" gravcomp="1">
        <inertial pos="0.016 0 -0.035" mass="0.03" diaginertia="0.00001 0.00001 0.000002"/>
        <joint name="finger2" axis="1 0 0"/>
        <geom class="g3_visual" type="box" size="0.004 0.009 0.035" pos="0.016 0 -0.035" material="g3_finger"/>
        <geom class="g3_visual" type="box" size="0.002 0.009 0.013" pos="0.010 0 -0.057" material="g3_pad"/>
        <geom class="g3_collision" type="box" size="0.004 0.009 0.035" pos="0.016 0 -0.035"/>
        <geom name="pad2" class="g3_pad" size="0.002 0.009 0.013" pos="0.010 0 -0.057"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="g3" name="finger0" joint="finger0"/>
    <position class="g3" name="finger1" joint="finger1"/>
    <position class="g3" name="finger2" joint="finger2"/>
  </actuator>
</mujoco>
