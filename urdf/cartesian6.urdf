<?xml version="1.0"?>
<!-- The paper's platform: a 6-DOF cartesian robot (x, y, z gantry + yaw-pitch-roll wrist) with a
     camera on the end effector. World z is up; at q = 0 the camera looks along world +x.
     Wrist: joint_4 about z, joint_5 about y, joint_6 about x (the optical axis); it is singular
     only at joint_5 = +-pi/2, outside its limits. Velocity limits exceed the paper's camera limits
     (1 m/s, 1.99 rad/s = 114 deg/s) with room for the lever arm of the hand-eye offset.
     camera_optical_frame: z forward, x right, y down (REP 103 optical convention); its fixed
     joint is the default hand-eye transform (the sim's `hand_eye.*` parameters override it).
     Masses, inertias and efforts are those of a small gantry, used by the sim's
     `robot_dynamics: dynamic` only (PyBullet motors; the kinematics ignore them): the x bridge
     8 kg, the y carriage 4 kg, the z ram 3 kg, the wrist 1.1 kg (yaw 0.5, pitch 0.3, tool 0.2,
     camera 0.1, the tool's centre of mass 0.02 m ahead of the wrist centre). Moved masses and
     the accelerations the efforts allow (in the wrist's home orientation):
       joint_1  16.1 kg, 100 N: 6.2 m/s^2
       joint_2   8.1 kg,  50 N: 6.2 m/s^2
       joint_3   4.1 kg,  70 N against 40.2 N of gravity: 7.3 m/s^2 up, 27 m/s^2 down
       joint_4  3.9e-3 kg m^2, 0.2 N m: 51 rad/s^2
       joint_5  1.9e-3 kg m^2, 0.3 N m against at most 0.088 N m of gravity: 110 rad/s^2
       joint_6  6.0e-4 kg m^2, 0.05 N m: 83 rad/s^2
     so the paper's first command (1 m/s) is reached within about 0.2 s (5 frames at 25 Hz). -->
<robot name="cartesian6">
  <material name="dark"><color rgba="0.1 0.1 0.1 1"/></material>

  <link name="base_link">
    <inertial><origin xyz="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>

  <link name="carriage_x">
    <inertial><origin xyz="0 0 0"/><mass value="8.0"/><inertia ixx="0.2" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.2"/></inertial>
    <visual><geometry><box size="0.1 0.1 0.1"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="joint_1" type="prismatic">
    <parent link="base_link"/><child link="carriage_x"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.5" upper="1.5" velocity="1.5" effort="100"/>
  </joint>

  <link name="carriage_y">
    <inertial><origin xyz="0 0 0"/><mass value="4.0"/><inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
    <visual><geometry><box size="0.1 0.1 0.1"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="joint_2" type="prismatic">
    <parent link="carriage_x"/><child link="carriage_y"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" velocity="1.5" effort="50"/>
  </joint>

  <link name="carriage_z">
    <inertial><origin xyz="0 0 0"/><mass value="3.0"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.005"/></inertial>
    <visual><geometry><box size="0.1 0.1 0.1"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="joint_3" type="prismatic">
    <parent link="carriage_y"/><child link="carriage_z"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0.0" upper="2.0" velocity="1.5" effort="70"/>
  </joint>

  <link name="wrist_yaw">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
    <visual><geometry><cylinder radius="0.04" length="0.06"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="carriage_z"/><child link="wrist_yaw"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" velocity="2.5" effort="0.2"/>
  </joint>

  <link name="wrist_pitch">
    <inertial><origin xyz="0 0 0"/><mass value="0.3"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <visual><origin rpy="1.5708 0 0"/><geometry><cylinder radius="0.035" length="0.06"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="joint_5" type="revolute">
    <parent link="wrist_yaw"/><child link="wrist_pitch"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.4" upper="1.4" velocity="2.5" effort="0.3"/>
  </joint>

  <link name="tool0">
    <inertial><origin xyz="0.02 0 0"/><mass value="0.2"/><inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0005"/></inertial>
    <visual><origin xyz="0.025 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.03" length="0.05"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="wrist_pitch"/><child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3.1416" upper="3.1416" velocity="2.5" effort="0.05"/>
  </joint>

  <link name="camera_optical_frame">
    <inertial><origin xyz="0 0 0"/><mass value="0.1"/><inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/></inertial>
  </link>
  <!-- optical z = tool x, optical x = tool -y, optical y = tool -z; 0.05 m ahead of the wrist centre -->
  <joint name="camera_joint" type="fixed">
    <parent link="tool0"/><child link="camera_optical_frame"/>
    <origin xyz="0.05 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>
</robot>
