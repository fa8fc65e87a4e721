<?xml version="1.0"?>
<!-- The gripper of ur5e_2f140.urdf alone (housing, fingers, grasp point), written
     by make_urdf.py; same links, masses and shapes. -->
<robot name="hand_2f140">
  <material name="pad_black"><color rgba="0.1 0.1 0.1 1"/></material>
  <link name="gripper_base">
    <inertial><origin xyz="0 0 0.06" rpy="0 0 0"/><mass value="0.7"/><inertia ixx="0.0012" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0008"/></inertial>
    <visual><origin xyz="0 0 0.065" rpy="0 0 0"/><geometry><box size="0.07 0.16 0.13"/></geometry><material name="pad_black"/></visual>
    <collision><origin xyz="0 0 0.065" rpy="0 0 0"/><geometry><box size="0.07 0.16 0.13"/></geometry></collision>
  </link>
  <joint name="finger_left_joint" type="prismatic">
    <parent link="gripper_base"/><child link="finger_left"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.07" effort="125.0" velocity="0.125"/>
  </joint>
  <link name="finger_left">
    <inertial><origin xyz="0 0.008 0.05" rpy="0 0 0"/><mass value="0.15"/><inertia ixx="0.00013" ixy="0" ixz="0" iyy="0.00013" iyz="0" izz="2e-05"/></inertial>
    <visual><origin xyz="0 0.008 0.05" rpy="0 0 0"/><geometry><box size="0.027 0.016 0.1"/></geometry><material name="pad_black"/></visual>
    <collision><origin xyz="0 0.008 0.05" rpy="0 0 0"/><geometry><box size="0.027 0.016 0.1"/></geometry></collision>
  </link>
  <joint name="finger_right_joint" type="prismatic">
    <parent link="gripper_base"/><child link="finger_right"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.07" effort="125.0" velocity="0.125"/>
  </joint>
  <link name="finger_right">
    <inertial><origin xyz="0 -0.008 0.05" rpy="0 0 0"/><mass value="0.15"/><inertia ixx="0.00013" ixy="0" ixz="0" iyy="0.00013" iyz="0" izz="2e-05"/></inertial>
    <visual><origin xyz="0 -0.008 0.05" rpy="0 0 0"/><geometry><box size="0.027 0.016 0.1"/></geometry><material name="pad_black"/></visual>
    <collision><origin xyz="0 -0.008 0.05" rpy="0 0 0"/><geometry><box size="0.027 0.016 0.1"/></geometry></collision>
  </link>
  <joint name="grasp_joint" type="fixed"><parent link="gripper_base"/><child link="grasp_center"/><origin xyz="0 0 0.2" rpy="0 0 0"/></joint>
  <link name="grasp_center">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.001"/><inertia ixx="1e-06" ixy="0" ixz="0" iyy="1e-06" iyz="0" izz="1e-06"/></inertial>
  </link>
</robot>
