<?xml version="1.0"?>
<!-- Fixed-joint merging, checked against fixed_merge_by_hand.urdf (the same robot with the
     fixed joints merged by hand; the numbers are worked out there). A battery on a fixed
     joint below the base, a camera on a fixed joint at the end of link 1, and joint 2 and
     the tool frame hanging from the camera. Not a real machine. -->
<robot name="fixed_merge">
  <link name="base">
    <inertial>
      <mass value="2.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.04"/>
    </inertial>
  </link>
  <joint name="battery_joint" type="fixed">
    <parent link="base"/>
    <child link="battery"/>
    <origin xyz="0 0 -0.1"/>
  </joint>
  <link name="battery">
    <inertial>
      <mass value="0.5"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 -0.05"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="6" velocity="5"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.1 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="link1"/>
    <child link="camera"/>
    <origin xyz="0.3 0 0" rpy="0 0 1.5707963267948966"/>
  </joint>
  <link name="camera">
    <inertial>
      <mass value="1.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.003"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="camera"/>
    <child link="tool"/>
    <origin xyz="0.05 0 0"/>
  </joint>
  <link name="tool"/>
  <joint name="wrist" type="continuous">
    <parent link="camera"/>
    <child link="link2"/>
    <origin xyz="0.1 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.05 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="2e-4" iyz="0" izz="2e-4"/>
    </inertial>
  </link>
</robot>
