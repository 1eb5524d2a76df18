<?xml version="1.0"?>
<!--
  Nao (H25, V3.3 and later) right arm: torso -> hand point, written by the cimodel project from the
  published Aldebaran link/joint tables (see ../shared/facts/nao-right-arm.md); no file was copied.
  Torso frame: X forward, Y to the robot's left, Z up. At the zero pose every joint frame is aligned with
  the torso and the arm points straight forward; the hand point is then at (0.21870, -0.11300, 0.08769) m.
  Offsets in metres, limits in rad, velocities in rad/s. HandOffsetZ is the table's 12.31 mm
  (the NAOqi-generated URDFs use 12.13 mm). Efforts are not published in the facts file; 0 means "unknown".
-->
<robot name="nao_right_arm">
  <link name="torso"/>
  <link name="RShoulder"/>
  <link name="RBicep"/>
  <link name="RElbow"/>
  <link name="RForeArm"/>
  <link name="r_wrist"/>
  <link name="r_hand_point"/>

  <!-- ShoulderOffsetY 98 mm (mirrored to -Y), ShoulderOffsetZ 100 mm -->
  <joint name="RShoulderPitch" type="revolute">
    <parent link="torso"/>
    <child link="RShoulder"/>
    <origin xyz="0 -0.098 0.100" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0857" upper="2.0857" velocity="8.27" effort="0"/>
  </joint>

  <joint name="RShoulderRoll" type="revolute">
    <parent link="RShoulder"/>
    <child link="RBicep"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.3265" upper="0.3142" velocity="7.19" effort="0"/>
  </joint>

  <!-- UpperArmLength 105 mm, ElbowOffsetY 15 mm (mirrored to -Y) -->
  <joint name="RElbowYaw" type="revolute">
    <parent link="RBicep"/>
    <child link="RElbow"/>
    <origin xyz="0.105 -0.015 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.0857" upper="2.0857" velocity="8.27" effort="0"/>
  </joint>

  <joint name="RElbowRoll" type="revolute">
    <parent link="RElbow"/>
    <child link="RForeArm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0349" upper="1.5446" velocity="7.19" effort="0"/>
  </joint>

  <!-- LowerArmLength 55.95 mm -->
  <joint name="RWristYaw" type="revolute">
    <parent link="RForeArm"/>
    <child link="r_wrist"/>
    <origin xyz="0.05595 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.8238" upper="1.8238" velocity="24.62" effort="0"/>
  </joint>

  <!-- HandOffsetX 57.75 mm, HandOffsetZ 12.31 mm (down) -->
  <joint name="RHandPoint" type="fixed">
    <parent link="r_wrist"/>
    <child link="r_hand_point"/>
    <origin xyz="0.05775 0 -0.01231" rpy="0 0 0"/>
  </joint>
</robot>
