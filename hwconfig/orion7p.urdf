<?xml version="1.0"?>
<!--
  Schilling Orion 7P kinematic model for orion-daemon.

  Geometry: the public "Oberon7" mock-up of the Orion 7P (uuv_manipulators,
  oberon7_description; the same numbers are in the DAVE simulator). No official
  URDF exists, so every number here is a configuration value to be replaced by
  the real arm's survey data.

  Chain: arm_base -> azimuth -> shoulder -> elbow -> roll -> pitch -> wrist -> tool.
  Revolute axes are +z of each joint frame except wrist (+x). Roll, pitch and
  wrist axes meet at the pitch joint (spherical wrist). The wrist link's +x is
  the tool axis (at q = 0 it points along -z of arm_base); the tool frame sits
  on it at the jaw tip, 0.21 m beyond the wrist flange.

  Limits: from the Orion 7P facts table. The wrist is continuous on the real
  arm; it is modelled as a revolute joint limited to +-2 pi so that every joint
  has one configuration coordinate.
  Velocity limits (rad/s) are the table's. Effort limits are guesses (only the
  wrist torque, 205 N m, is a published figure).
  Masses: 54 kg in air in total, split by rough link volume (not measured).
-->
<robot name="orion7p">
  <link name="arm_base">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="6.0"/>
      <inertia ixx="0.020" ixy="0" ixz="0" iyy="0.020" iyz="0" izz="0.024"/>
    </inertial>
  </link>

  <joint name="azimuth" type="revolute">
    <parent link="arm_base"/>
    <child link="azimuth_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.0471975511965976" upper="1.0471975511965976" effort="900" velocity="0.17"/>
  </joint>

  <link name="azimuth_link">
    <inertial>
      <origin xyz="0.035 0 0.008" rpy="0 0 0"/>
      <mass value="7.0"/>
      <inertia ixx="0.025" ixy="0" ixz="0" iyy="0.030" iyz="0" izz="0.028"/>
    </inertial>
  </link>

  <joint name="shoulder" type="revolute">
    <parent link="azimuth_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0.06955 0.00015 0.01536" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="1200" velocity="0.17"/>
  </joint>

  <!-- Upper arm: shoulder to elbow. -->
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0.278 -0.006 0" rpy="0 0 0"/>
      <mass value="13.0"/>
      <inertia ixx="0.030" ixy="0" ixz="0" iyy="0.360" iyz="0" izz="0.360"/>
    </inertial>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="shoulder_link"/>
    <child link="elbow_link"/>
    <origin xyz="0.55616 -0.01229 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="1.0471975511965976" effort="900" velocity="0.15"/>
  </joint>

  <!-- Elbow housing: elbow to roll joint. -->
  <link name="elbow_link">
    <inertial>
      <origin xyz="0.067 -0.097 0" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.060" ixy="0" ixz="0" iyy="0.040" iyz="0" izz="0.080"/>
    </inertial>
  </link>

  <joint name="roll" type="revolute">
    <parent link="elbow_link"/>
    <child link="roll_link"/>
    <origin xyz="0.1349014 -0.1936267 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.356194490192345" upper="2.356194490192345" effort="400" velocity="0.25"/>
  </joint>

  <!-- Forearm: roll joint to pitch joint. -->
  <link name="roll_link">
    <inertial>
      <origin xyz="0 0 0.158" rpy="0 0 0"/>
      <mass value="8.0"/>
      <inertia ixx="0.075" ixy="0" ixz="0" iyy="0.075" iyz="0" izz="0.012"/>
    </inertial>
  </link>

  <joint name="pitch" type="revolute">
    <parent link="roll_link"/>
    <child link="pitch_link"/>
    <origin xyz="0 0 0.31595760629823427" rpy="-1.5707963267948966 -1.5707963267948966 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="400" velocity="0.30"/>
  </joint>

  <!-- Wrist housing: pitch joint to wrist flange, along the tool axis (+x). -->
  <link name="pitch_link">
    <inertial>
      <origin xyz="0.0965 0 0" rpy="0 0 0"/>
      <mass value="6.0"/>
      <inertia ixx="0.008" ixy="0" ixz="0" iyy="0.024" iyz="0" izz="0.024"/>
    </inertial>
  </link>

  <joint name="wrist" type="revolute">
    <parent link="pitch_link"/>
    <child link="wrist_link"/>
    <origin xyz="0.19304 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="205" velocity="0.15"/>
  </joint>

  <!-- Wrist and parallel jaw. -->
  <link name="wrist_link">
    <inertial>
      <origin xyz="0.10 0 0" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.006" ixy="0" ixz="0" iyy="0.016" iyz="0" izz="0.016"/>
    </inertial>
  </link>

  <!-- Jaw tip, on the tool axis (+x of wrist_link). -->
  <joint name="tool_joint" type="fixed">
    <parent link="wrist_link"/>
    <child link="tool_link"/>
    <origin xyz="0.21 0 0" rpy="0 0 0"/>
  </joint>

  <link name="tool_link"/>
</robot>
