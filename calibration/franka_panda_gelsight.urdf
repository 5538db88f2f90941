<?xml version="1.0"?>
<!--
  Franka Emika Panda arm with Franka Hand and two GelSight Mini tactile sensors.

  Written for tapvla-convert from the published Franka kinematic parameters
  (modified / Craig Denavit-Hartenberg table, joint limits, flange and hand offsets);
  it is not a copy of franka_description. Geometry is boxes and cylinders and the
  inertials are rough approximations: good for forward kinematics and visualisation,
  not for dynamics.

  Arm joint origins equal the modified-DH transforms Rx(alpha) Tx(a) Tz(d), joint axis z:
    a     = [0, 0, 0, 0.0825, -0.0825, 0, 0.088]
    d     = [0.333, 0, 0.316, 0, 0.384, 0, 0]
    alpha = [0, -pi/2, pi/2, pi/2, -pi/2, pi/2, pi/2]
  panda_link8 (flange) is 0.107 m along link7 z; panda_hand is the flange turned -pi/4
  about z; panda_hand_tcp is 0.1034 m along hand z.

  Gripper: both finger joints move 0..0.04 m; panda_finger_joint2 mimics joint1. A finger
  joint value is half the gripper width, the width being the distance between the two
  gel surfaces.

  Sensor frames (left_gelsight, right_gelsight): origin on the gel surface at the centre
  of the sensing area, z = outward gel normal (towards the other finger).
    left:  x = hand x,  y = hand z   (quaternion xyzw 0.70710678 0 0 0.70710678 in its finger)
    right: x = -hand x, y = hand z   (mirrored; quaternion xyzw 0 0.70710678 0.70710678 0)
-->
<robot name="franka_panda_gelsight">
  <material name="panda_white"><color rgba="0.95 0.95 0.95 1"/></material>
  <material name="panda_grey"><color rgba="0.3 0.3 0.3 1"/></material>
  <material name="gelsight_black"><color rgba="0.08 0.08 0.08 1"/></material>

  <!-- links -->
  <link name="panda_link0">
    <visual>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="2.92"/>
      <inertia ixx="7.3973e-03" ixy="0" ixz="0" iyy="7.3973e-03" iyz="0" izz="5.2560e-03"/>
    </inertial>
  </link>
  <link name="panda_link1">
    <visual>
      <origin xyz="0 0 -0.095" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.19"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.095" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.19"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 -0.095" rpy="0 0 0"/>
      <mass value="2.74"/>
      <inertia ixx="1.0709e-02" ixy="0" ixz="0" iyy="1.0709e-02" iyz="0" izz="4.9320e-03"/>
    </inertial>
  </link>
  <link name="panda_link2">
    <visual>
      <origin xyz="0 -0.08 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.16"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 -0.08 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.16"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.08 0" rpy="1.5707963267948966 0 0"/>
      <mass value="2.74"/>
      <inertia ixx="8.3113e-03" ixy="0" ixz="0" iyy="8.3113e-03" iyz="0" izz="4.9320e-03"/>
    </inertial>
  </link>
  <link name="panda_link3">
    <visual>
      <origin xyz="0 0 -0.075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.15"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.15"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 -0.075" rpy="0 0 0"/>
      <mass value="2.38"/>
      <inertia ixx="6.2624e-03" ixy="0" ixz="0" iyy="6.2624e-03" iyz="0" izz="3.5997e-03"/>
    </inertial>
  </link>
  <link name="panda_link4">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.38"/>
      <inertia ixx="4.6559e-03" ixy="0" ixz="0" iyy="4.6559e-03" iyz="0" izz="3.5997e-03"/>
    </inertial>
  </link>
  <link name="panda_link5">
    <visual>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.26"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.26"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <mass value="2.74"/>
      <inertia ixx="1.7148e-02" ixy="0" ixz="0" iyy="1.7148e-02" iyz="0" izz="3.4250e-03"/>
    </inertial>
  </link>
  <link name="panda_link6">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.08"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.08"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.55"/>
      <inertia ixx="1.7954e-03" ixy="0" ixz="0" iyy="1.7954e-03" iyz="0" izz="1.9375e-03"/>
    </inertial>
  </link>
  <link name="panda_link7">
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.1"/></geometry>
      <material name="panda_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.1"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="0.54"/>
      <inertia ixx="7.2338e-04" ixy="0" ixz="0" iyy="7.2338e-04" iyz="0" izz="5.4675e-04"/>
    </inertial>
  </link>
  <link name="panda_link8"/>
  <link name="panda_hand">
    <visual>
      <origin xyz="0 0 0.029" rpy="0 0 0"/>
      <geometry><box size="0.06 0.2 0.058"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.029" rpy="0 0 0"/>
      <geometry><box size="0.06 0.2 0.058"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.029" rpy="0 0 0"/>
      <mass value="0.73"/>
      <inertia ixx="2.6380e-03" ixy="0" ixz="0" iyy="4.2364e-04" iyz="0" izz="2.6523e-03"/>
    </inertial>
  </link>
  <link name="panda_hand_tcp"/>
  <link name="panda_leftfinger">
    <visual>
      <origin xyz="0 0.028 0.03" rpy="0 0 0"/>
      <geometry><box size="0.02 0.008 0.06"/></geometry>
      <material name="panda_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.028 0.03" rpy="0 0 0"/>
      <geometry><box size="0.02 0.008 0.06"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0.028 0.03" rpy="0 0 0"/>
      <mass value="0.015"/>
      <inertia ixx="4.5800e-06" ixy="0" ixz="0" iyy="5.0000e-06" iyz="0" izz="5.8000e-07"/>
    </inertial>
  </link>
  <link name="panda_rightfinger">
    <visual>
      <origin xyz="0 -0.028 0.03" rpy="0 0 0"/>
      <geometry><box size="0.02 0.008 0.06"/></geometry>
      <material name="panda_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.028 0.03" rpy="0 0 0"/>
      <geometry><box size="0.02 0.008 0.06"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.028 0.03" rpy="0 0 0"/>
      <mass value="0.015"/>
      <inertia ixx="4.5800e-06" ixy="0" ixz="0" iyy="5.0000e-06" iyz="0" izz="5.8000e-07"/>
    </inertial>
  </link>
  <link name="left_gelsight">
    <visual>
      <origin xyz="0 0 -0.012" rpy="0 0 0"/>
      <geometry><box size="0.028 0.032 0.024"/></geometry>
      <material name="gelsight_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.012" rpy="0 0 0"/>
      <geometry><box size="0.028 0.032 0.024"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 -0.012" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="2.6667e-06" ixy="0" ixz="0" iyy="2.2667e-06" iyz="0" izz="3.0133e-06"/>
    </inertial>
  </link>
  <link name="right_gelsight">
    <visual>
      <origin xyz="0 0 -0.012" rpy="0 0 0"/>
      <geometry><box size="0.028 0.032 0.024"/></geometry>
      <material name="gelsight_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.012" rpy="0 0 0"/>
      <geometry><box size="0.028 0.032 0.024"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 -0.012" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="2.6667e-06" ixy="0" ixz="0" iyy="2.2667e-06" iyz="0" izz="3.0133e-06"/>
    </inertial>
  </link>

  <!-- arm: modified-DH origins, official position/velocity/effort limits -->
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.1750"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.1750"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.1750"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.1750"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.6100"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.6100"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.6100"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>

  <!-- Franka Hand -->
  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.7853981633974483"/>
  </joint>
  <joint name="panda_hand_tcp_joint" type="fixed">
    <parent link="panda_hand"/>
    <child link="panda_hand_tcp"/>
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
  </joint>
  <joint name="panda_finger_joint1" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.04" effort="100" velocity="0.2"/>
  </joint>
  <joint name="panda_finger_joint2" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="0.04" effort="100" velocity="0.2"/>
    <mimic joint="panda_finger_joint1"/>
  </joint>

  <!-- GelSight Mini gel-surface frames -->
  <joint name="left_gelsight_joint" type="fixed">
    <parent link="panda_leftfinger"/>
    <child link="left_gelsight"/>
    <origin xyz="0 0 0.045" rpy="1.5707963267948966 0 0"/>
  </joint>
  <joint name="right_gelsight_joint" type="fixed">
    <parent link="panda_rightfinger"/>
    <child link="right_gelsight"/>
    <origin xyz="0 0 0.045" rpy="1.5707963267948966 0 3.141592653589793"/>
  </joint>
</robot>
