<?xml version="1.0"?>
<!-- UR5e-like arm with a Robotiq 2F-140-like gripper, written by make_urdf.py.
     Kinematics, masses, centres of mass and inertias: Universal Robots, 'DH parameters
     for calculations of kinematics and dynamics' (UR5e). Limits: UR5e technical
     specification (180 deg/s, +-360 deg, elbow +-180 deg, 150/150/150/28/28/28 N m).
     Gripper: Robotiq 2F-140 product sheet (stroke 140 mm, grip force 10-125 N, about
     1 kg). Collision shapes are primitives. Joint i sits at (a[i-1], 0, d[i-1]) with
     rpy (alpha[i-1], 0, 0) in link i-1; tool0 is d6 past joint 6. -->
<robot name="ur5e_2f140">
  <material name="ur_grey"><color rgba="0.7 0.72 0.75 1"/></material>
  <material name="ur_blue"><color rgba="0.2 0.45 0.8 1"/></material>
  <material name="pad_black"><color rgba="0.1 0.1 0.1 1"/></material>
  <link name="base_link">
    <inertial><origin xyz="0 0 0.03" rpy="0 0 0"/><mass value="4.0"/><inertia ixx="0.0044" ixy="0" ixz="0" iyy="0.0044" iyz="0" izz="0.0072"/></inertial>
    <visual><origin xyz="0 0 0.045" rpy="0 0 0"/><geometry><cylinder radius="0.075" length="0.15"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="0 0 0.045" rpy="0 0 0"/><geometry><cylinder radius="0.075" length="0.15"/></geometry></collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" effort="150.0" velocity="3.141593"/>
  </joint>
  <link name="link1">
    <inertial><origin xyz="0 -0.00193 0.13689" rpy="1.5708 0 0"/><mass value="3.761"/><inertia ixx="0.0084" ixy="0" ixz="0" iyy="0.0064" iyz="0" izz="0.0084"/></inertial>
    <visual><origin xyz="0 0 0.08125" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1625"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="0 0 0.08125" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1625"/></geometry></collision>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.1625" rpy="1.5708 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" effort="150.0" velocity="3.141593"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="-0.2125 0 0.11336" rpy="0 0 0"/><mass value="8.058"/><inertia ixx="0.0078" ixy="0" ixz="0" iyy="0.21" iyz="0" izz="0.21"/></inertial>
    <visual><origin xyz="-0.2125 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.055" length="0.425"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="-0.2125 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.055" length="0.425"/></geometry></collision>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.141593" upper="3.141593" effort="150.0" velocity="3.141593"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="-0.2422 0 0.0265" rpy="0 0 0"/><mass value="2.846"/><inertia ixx="0.0016" ixy="0" ixz="0" iyy="0.0462" iyz="0" izz="0.0462"/></inertial>
    <visual><origin xyz="-0.1961 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.045" length="0.3922"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="-0.1961 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.045" length="0.3922"/></geometry></collision>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="-0.3922 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" effort="28.0" velocity="3.141593"/>
  </joint>
  <link name="link4">
    <inertial><origin xyz="0 -0.01634 0.1315" rpy="1.5708 0 0"/><mass value="1.37"/><inertia ixx="0.0016" ixy="0" ixz="0" iyy="0.0016" iyz="0" izz="0.0009"/></inertial>
    <visual><origin xyz="0 0 0.06665" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.1333"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="0 0 0.06665" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.1333"/></geometry></collision>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0 0 0.1333" rpy="1.5708 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" effort="28.0" velocity="3.141593"/>
  </joint>
  <link name="link5">
    <inertial><origin xyz="0 0.01634 0.0979" rpy="-1.5708 0 0"/><mass value="1.3"/><inertia ixx="0.0016" ixy="0" ixz="0" iyy="0.0016" iyz="0" izz="0.0009"/></inertial>
    <visual><origin xyz="0 0 0.04985" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.0997"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="0 0 0.04985" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.0997"/></geometry></collision>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0.0997" rpy="-1.5708 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" effort="28.0" velocity="3.141593"/>
  </joint>
  <link name="link6">
    <inertial><origin xyz="0 0 0.098441" rpy="0 0 0"/><mass value="0.365"/><inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/></inertial>
    <visual><origin xyz="0 0 0.0498" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.0996"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="0 0 0.0498" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.0996"/></geometry></collision>
  </link>
  <joint name="tool0_joint" type="fixed"><parent link="link6"/><child link="tool0"/><origin xyz="0 0 0.0996" rpy="0 0 0"/></joint>
  <link name="tool0">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.001"/><inertia ixx="1e-06" ixy="0" ixz="0" iyy="1e-06" iyz="0" izz="1e-06"/></inertial>
  </link>
  <joint name="gripper_joint" type="fixed"><parent link="tool0"/><child link="gripper_base"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>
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
