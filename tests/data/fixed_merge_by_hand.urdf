<?xml version="1.0"?>
<!-- fixed_merge.urdf with its fixed joints merged by hand.
     Base + battery: mass 2 + 0.5 = 2.5 kg, CoM z = (2 * 0 + 0.5 * -0.1) / 2.5 = -0.02 m.
       Inertia about it: base diag(0.02, 0.02, 0.04) + 2 * 0.02^2 = 0.0008 on xx, yy;
       battery diag(0.001, 0.002, 0.001) + 0.5 * 0.08^2 = 0.0032 on xx, yy;
       sum diag(0.025, 0.026, 0.041). Joint origins stay in the root link frame.
     Link 1 + camera: mass 2 kg, CoM x = (0.1 + 0.3) / 2 = 0.2 m.
       Inertia about it: link1 diag(0.001, 0.01, 0.01) + 1 * 0.1^2 on yy, zz;
       camera turned by Rz(pi/2): diag(0.002, 0.001, 0.003) + 1 * 0.1^2 on yy, zz;
       sum diag(0.003, 0.031, 0.033).
     Frames in link 1: the camera at (0.3, 0, 0) turned by yaw pi/2, so the tool at
       (0.3, 0.05, 0) and joint 2 at (0.3, 0.1, 0) with rpy (0, 0, pi/2). -->
<robot name="fixed_merge">
  <link name="base">
    <inertial>
      <origin xyz="0 0 -0.02"/>
      <mass value="2.5"/>
      <inertia ixx="0.025" ixy="0" ixz="0" iyy="0.026" iyz="0" izz="0.041"/>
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
      <origin xyz="0.2 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.031" iyz="0" izz="0.033"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="link1"/>
    <child link="tool"/>
    <origin xyz="0.3 0.05 0"/>
  </joint>
  <link name="tool"/>
  <joint name="wrist" type="continuous">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.3 0.1 0" rpy="0 0 1.5707963267948966"/>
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
