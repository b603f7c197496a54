<?xml version="1.0"?>
<!-- The seed paper's arm (rise_jax/data/paper_arm.toml) written as URDF: the same numbers,
     loading to the same model (tests/test_urdf.py). Joint 1 is revolute with an effort
     limit equal to the model-file default, joint 2 continuous without one. -->
<robot name="paper_arm">
  <link name="base">
    <inertial>
      <mass value="2.4"/>
      <inertia ixx="0.025" ixy="0" ixz="0" iyy="0.025" iyz="0" izz="0.05"/>
    </inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 -0.08" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="5" velocity="10"/>
  </joint>
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.125 0 0"/>
      <mass value="0.41"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="elbow" type="continuous">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.25 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <link name="forearm">
    <inertial>
      <origin xyz="0.065 0 0"/>
      <mass value="0.16"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="2.3e-4" iyz="0" izz="2.3e-4"/>
    </inertial>
  </link>
</robot>
