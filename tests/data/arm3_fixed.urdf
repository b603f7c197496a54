<?xml version="1.0"?>
<!-- A test arm for the URDF importer: 3 moving joints (z, y and an oblique non-unit axis),
     non-zero rpy on joint and inertial origins, a root inertial offset in xyz and rpy,
     a fixed arm mount between the base and joint 1 (merged into the base), a wrist
     camera on two fixed joints (merged into link 3; its optical frame has no inertial),
     and a massless "tool" frame: the default tool point. Not a real machine. -->
<robot name="arm3_fixed">
  <link name="airframe">
    <inertial>
      <origin xyz="0.01 -0.005 0.02" rpy="0.05 -0.1 0.2"/>
      <mass value="1.8"/>
      <inertia ixx="0.03" ixy="0.001" ixz="-0.0008" iyy="0.028" iyz="0.0006" izz="0.05"/>
    </inertial>
  </link>
  <joint name="mount_joint" type="fixed">
    <parent link="airframe"/>
    <child link="arm_mount"/>
    <origin xyz="0.05 0 -0.05" rpy="0 0 0.3"/>
  </joint>
  <link name="arm_mount">
    <inertial>
      <origin xyz="0 0.005 -0.01" rpy="0.2 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1.2e-4" iyz="0" izz="5e-5"/>
    </inertial>
  </link>
  <joint name="yaw_joint" type="revolute">
    <parent link="arm_mount"/>
    <child link="link1"/>
    <origin xyz="0 0.01 -0.03" rpy="0.1 0.2 -0.3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="4" velocity="6"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.01 0.02 -0.05" rpy="0.3 0 0.1"/>
      <mass value="0.3"/>
      <inertia ixx="0.006" ixy="0.001" ixz="-0.0005" iyy="0.008" iyz="0.0007" izz="0.005"/>
    </inertial>
  </link>
  <joint name="pitch_joint" type="continuous">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 -0.1" rpy="0 1.1 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.09 -0.012 0.008" rpy="0 0 -0.2"/>
      <mass value="0.25"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.0045"/>
    </inertial>
  </link>
  <joint name="wrist_joint" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.2 0.01 0" rpy="-0.4 0 0.25"/>
    <axis xyz="1 0.5 0"/>
    <limit lower="-2" upper="2" effort="1.5" velocity="8"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.04 0.005 -0.01"/>
      <mass value="0.12"/>
      <inertia ixx="0.0002" ixy="-0.00004" ixz="0.00003" iyy="0.0015" iyz="0.00002" izz="0.0016"/>
    </inertial>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="link3"/>
    <child link="camera"/>
    <origin xyz="0.06 0 0.03" rpy="0 -0.5 0.2"/>
  </joint>
  <link name="camera">
    <inertial>
      <origin xyz="0.01 0 0" rpy="0 0 0.4"/>
      <mass value="0.05"/>
      <inertia ixx="2e-5" ixy="1e-6" ixz="0" iyy="3e-5" iyz="-2e-6" izz="3.5e-5"/>
    </inertial>
  </link>
  <joint name="camera_optical_joint" type="fixed">
    <parent link="camera"/>
    <child link="camera_optical"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>
  <link name="camera_optical"/>
  <joint name="tool_joint" type="fixed">
    <parent link="link3"/>
    <child link="tool"/>
    <origin xyz="0.12 0 0" rpy="0 0.3 0"/>
  </joint>
  <link name="tool"/>
</robot>
