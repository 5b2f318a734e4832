<?xml version="1.0"?>
<!-- GENERATED from config/machine.yaml by `python -m excavator_control.core.arm`;
     do not edit by hand. Frame: x forward, y up (gravity along -y), joints about z. -->
<robot name="excavator_arm">
  <link name="base_link"/>
  <link name="boom_link">
    <inertial>
      <origin xyz="0.769 0.288 0" rpy="0 0 0"/>
      <mass value="60.9"/>
      <inertia ixx="10.22" ixy="0" ixz="0" iyy="10.22" iyz="0" izz="10.22"/>
    </inertial>
  </link>
  <joint name="boom" type="revolute">
    <parent link="base_link"/>
    <child link="boom_link"/>
    <origin xyz="0.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.47298422729046335" upper="1.0925761117484503" effort="10690.0" velocity="1.4"/>
  </joint>
  <link name="arm_link">
    <inertial>
      <origin xyz="0.169 0.17 0" rpy="0 0 0"/>
      <mass value="34.9"/>
      <inertia ixx="4.56" ixy="0" ixz="0" iyy="4.56" iyz="0" izz="4.56"/>
    </inertial>
  </link>
  <joint name="arm" type="revolute">
    <parent link="boom_link"/>
    <child link="arm_link"/>
    <origin xyz="1.5375 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.584832622203602" upper="-0.5096361415823443" effort="8130.0" velocity="1.85"/>
  </joint>
  <link name="bucket_link">
    <inertial>
      <origin xyz="0.217 0.125 0" rpy="0 0 0"/>
      <mass value="14.2"/>
      <inertia ixx="0.455" ixy="0" ixz="0" iyy="0.455" iyz="0" izz="0.455"/>
    </inertial>
  </link>
  <joint name="bucket" type="revolute">
    <parent link="arm_link"/>
    <child link="bucket_link"/>
    <origin xyz="0.7875 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.865830631774689" upper="0.783652834145454" effort="3180.0" velocity="4.7"/>
  </joint>
  <link name="tip"/>
  <joint name="tip_fixed" type="fixed">
    <parent link="bucket_link"/>
    <child link="tip"/>
    <origin xyz="0.4252 0 0" rpy="0 0 0"/>
  </joint>
</robot>
