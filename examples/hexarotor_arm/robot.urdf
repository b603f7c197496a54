<?xml version="1.0"?>
<!-- A hexarotor (3.8 kg airframe, 0.55 m motor-to-motor) carrying a 3-DoF arm under its
     belly: a shoulder yaw turret about body z, an elbow pitch about y and a wrist pitch
     about y, with a gripper and a massless "tool" frame at the wrist's tip (the default
     tool point). At zero joint angles the arm hangs straight down along -z. Inertias are
     those of solid primitives (cylinders and rods) of the stated masses. -->
<robot name="hexarotor_arm">
  <link name="airframe">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="3.8"/>
      <inertia ixx="0.08" ixy="0" ixz="0" iyy="0.08" iyz="0" izz="0.15"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.275" length="0.08"/></geometry>
    </visual>
  </link>
  <joint name="arm_mount_joint" type="fixed">
    <parent link="airframe"/>
    <child link="arm_mount"/>
    <origin xyz="0 0 -0.07" rpy="0 0 0"/>
  </joint>
  <!-- the mount plate and shoulder servo, fixed to the airframe (merged into the base) -->
  <link name="arm_mount">
    <inertial>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <mass value="0.12"/>
      <inertia ixx="1.2e-4" ixy="0" ixz="0" iyy="1.2e-4" iyz="0" izz="2.0e-4"/>
    </inertial>
    <visual>
      <geometry><box size="0.1 0.1 0.02"/></geometry>
    </visual>
  </link>
  <joint name="shoulder_yaw" type="revolute">
    <parent link="arm_mount"/>
    <child link="turret"/>
    <origin xyz="0 0 -0.03" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="3.0" velocity="4.0"/>
  </joint>
  <!-- turret: a cylinder r = 0.04 m, h = 0.05 m, 0.15 kg, with the elbow servo -->
  <link name="turret">
    <inertial>
      <origin xyz="0 0 -0.025" rpy="0 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="9.1e-5" ixy="0" ixz="0" iyy="9.1e-5" iyz="0" izz="1.2e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.025"/>
      <geometry><cylinder radius="0.04" length="0.05"/></geometry>
    </visual>
  </link>
  <joint name="elbow_pitch" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 -0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="4.0" velocity="4.0"/>
  </joint>
  <!-- upper arm: a carbon tube 0.25 m long, 0.3 kg with the wrist servo at its end -->
  <link name="upper_arm">
    <inertial>
      <origin xyz="0 0 -0.14" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="1.6e-3" ixy="0" ixz="0" iyy="1.6e-3" iyz="0" izz="4.0e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.125"/>
      <geometry><cylinder radius="0.015" length="0.25"/></geometry>
    </visual>
  </link>
  <joint name="wrist_pitch" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 -0.25" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="2.0" velocity="5.0"/>
  </joint>
  <!-- forearm: a 0.12 m tube and a small gripper, 0.15 kg together -->
  <link name="forearm">
    <inertial>
      <origin xyz="0 0 -0.09" rpy="0 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="3.5e-4" ixy="0" ixz="0" iyy="3.3e-4" iyz="0" izz="3.0e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.07"/>
      <geometry><cylinder radius="0.012" length="0.14"/></geometry>
    </visual>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="forearm"/>
    <child link="tool"/>
    <origin xyz="0 0 -0.15" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
