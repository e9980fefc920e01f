<?xml version="1.0"?>
<!--
  The RT100-like arm of rt100.urdf with the gripper of the tower task (Valencia 1996, section 5;
  docs/sources.md): the two LEDs straddle the wrist axis (+-25 mm along the gripper's x, 0.11 m
  below the wrist joint), so their midpoint, the end point, lies ON the wrist axis and does not
  move when the wrist turns; a thin rod down the axis ends in a suction pad (link "pad",
  16 mm across, its face 0.125 m below the wrist joint, 15 mm below the end point). The pad
  grips a block by a fixed constraint made when it touches the block's top
  (sim.workcell.gripper). Everything else is rt100.urdf.
-->
<robot name="rt100">
  <material name="grey"><color rgba="0.55 0.55 0.58 1"/></material>
  <material name="orange"><color rgba="0.90 0.50 0.10 1"/></material>
  <material name="dark"><color rgba="0.20 0.20 0.22 1"/></material>
  <material name="led"><color rgba="1 0 0 1"/></material>

  <link name="base_link">
    <inertial><origin xyz="0 0 0.55"/><mass value="20"/>
      <inertia ixx="2" ixy="0" ixz="0" iyy="2" iyz="0" izz="0.1"/></inertial>
    <visual><origin xyz="0 0 0.01"/><geometry><box size="0.30 0.30 0.02"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.55"/><geometry><box size="0.10 0.10 1.10"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0.01"/><geometry><box size="0.30 0.30 0.02"/></geometry></collision>
    <collision><origin xyz="0 0 0.55"/><geometry><box size="0.10 0.10 1.10"/></geometry></collision>
  </link>

  <joint name="column" type="prismatic">
    <parent link="base_link"/><child link="carriage"/>
    <origin xyz="0 0 0.16" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.9" effort="500" velocity="0.5"/>
  </joint>
  <link name="carriage">
    <inertial><mass value="3"/><inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
    <visual><geometry><box size="0.16 0.16 0.08"/></geometry><material name="dark"/></visual>
    <collision><geometry><box size="0.16 0.16 0.08"/></geometry></collision>
  </link>

  <joint name="shoulder" type="revolute">
    <parent link="carriage"/><child link="upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.6" upper="2.6" effort="200" velocity="2"/>
  </joint>
  <link name="upper_arm">
    <inertial><origin xyz="0.175 0 0"/><mass value="2"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
    <visual><origin xyz="0.175 0 0"/><geometry><box size="0.43 0.08 0.05"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0.175 0 0"/><geometry><box size="0.43 0.08 0.05"/></geometry></collision>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/>
    <origin xyz="0.35 0 -0.05" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.7" upper="2.7" effort="100" velocity="2"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0.175 0 0"/><mass value="1"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0.175 0 0"/><geometry><box size="0.40 0.06 0.04"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0.175 0 0"/><geometry><box size="0.40 0.06 0.04"/></geometry></collision>
  </link>

  <joint name="wrist_yaw" type="revolute">
    <parent link="forearm"/><child link="gripper"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="20" velocity="3"/>
  </joint>
  <link name="gripper">
    <inertial><origin xyz="0 0 -0.05"/><mass value="0.3"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0003" iyz="0" izz="0.0001"/></inertial>
    <!-- rod down the wrist axis ending in a suction pad (link "pad") between the two LEDs -->
    <visual><origin xyz="0 0 -0.0585"/><geometry><cylinder radius="0.006" length="0.117"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 -0.0585"/><geometry><cylinder radius="0.006" length="0.117"/></geometry></collision>
  </link>

  <joint name="led_a_joint" type="fixed">
    <parent link="gripper"/><child link="led_a"/>
    <origin xyz="0.025 0 -0.11" rpy="0 0 0"/>
  </joint>
  <link name="led_a">
    <inertial><mass value="0.001"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>
    <visual><geometry><sphere radius="0.005"/></geometry><material name="led"/></visual>
    <collision><geometry><sphere radius="0.005"/></geometry></collision>
  </link>

  <joint name="led_b_joint" type="fixed">
    <parent link="gripper"/><child link="led_b"/>
    <origin xyz="-0.025 0 -0.11" rpy="0 0 0"/>
  </joint>
  <link name="led_b">
    <inertial><mass value="0.001"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>
    <visual><geometry><sphere radius="0.005"/></geometry><material name="led"/></visual>
    <collision><geometry><sphere radius="0.005"/></geometry></collision>
  </link>

  <joint name="pad_joint" type="fixed">
    <parent link="gripper"/><child link="pad"/>
    <origin xyz="0 0 -0.121" rpy="0 0 0"/>
  </joint>
  <link name="pad">
    <inertial><mass value="0.01"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
    <visual><geometry><cylinder radius="0.008" length="0.008"/></geometry><material name="dark"/></visual>
    <collision><geometry><cylinder radius="0.008" length="0.008"/></geometry></collision>
  </link>
</robot>
