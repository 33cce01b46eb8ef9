<!-- zgrasp scene: table (top at z = 0), table materials, lights and physics options. The arm
     (robot.xml), one gripper (gripper_*.xml) and the objects are added by grasp_sim.world with
     MjSpec. Table materials are picked per scene (geom_matid) and tinted (mat_rgba); textures
     are deliberately low-contrast so that objects stay distinguishable. -->
<mujoco model="zgrasp_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"
          noslip_iterations="3">
    <flag sleep="enable"/>
  </option>
  <size memory="8M"/>

  <visual>
    <!-- sized for the 224x224 gripper camera: software GL (llvmpipe) pays per pixel -->
    <global offwidth="224" offheight="224"/>
    <quality shadowsize="1024" offsamples="0"/>
    <headlight ambient="0.15 0.15 0.15" diffuse="0.25 0.25 0.25" specular="0 0 0"/>
    <map znear="0.01" shadowclip="0.5"/>
  </visual>

  <asset>
    <texture name="table_flat" type="2d" builtin="flat" rgb1="0.85 0.85 0.85" width="16" height="16"/>
    <texture name="table_gradient" type="2d" builtin="gradient" rgb1="0.92 0.92 0.92"
             rgb2="0.74 0.74 0.74" width="256" height="256"/>
    <texture name="table_checker" type="2d" builtin="checker" rgb1="0.84 0.84 0.84"
             rgb2="0.77 0.77 0.77" width="256" height="256"/>
    <texture name="table_noise" type="2d" builtin="flat" rgb1="0.84 0.84 0.84" mark="random"
             random="0.25" markrgb="0.74 0.74 0.74" width="512" height="512"/>
    <material name="table_flat" texture="table_flat" specular="0.1" shininess="0.1"/>
    <material name="table_gradient" texture="table_gradient" specular="0.15" shininess="0.2"/>
    <material name="table_checker" texture="table_checker" texrepeat="12 12" specular="0.1"
              shininess="0.1"/>
    <material name="table_noise" texture="table_noise" texrepeat="6 6" specular="0.05"
              shininess="0.05"/>
  </asset>

  <worldbody>
    <!-- 1.8 x 1.8 m table, top at z = 0; contype 1 / conaffinity 3 touches objects and robot -->
    <geom name="table" type="box" size="0.9 0.9 0.02" pos="0.1 0 -0.02" material="table_flat"
          contype="1" conaffinity="3" friction="0.8 0.005 0.0001" group="0"/>
    <light name="key" type="directional" pos="0.4 0.3 2.0" dir="0 -0.15 -1" castshadow="true"
           diffuse="0.7 0.7 0.7" ambient="0.2 0.2 0.2" specular="0.2 0.2 0.2"/>
    <light name="fill" type="directional" pos="0.3 -0.5 2.0" dir="0 0.25 -1" castshadow="false"
           diffuse="0.25 0.25 0.25" ambient="0.05 0.05 0.05" specular="0 0 0"/>
  </worldbody>
</mujoco>
