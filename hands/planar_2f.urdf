<?xml version="1.0"?>
<!--
  planar_2f: the planar two-finger hand of Rosales et al., ICRA 2012, Example 1 (Table II),
  as fixed by kinegrasp SPEC.md section 2 "Example 1". Kinematics only, SI units.

  Sources of the numbers:
  - Finger bases at x = +0.01 (right) and x = -0.01 (left) m in the palm frame, y = z = 0,
    fingers along the palm's +y: SPEC section 2, Example 1.
  - Phalanges 0.01 m (paper: 1 cm): each link frame sits at its joint, phalanx along the link's
    +y, so each distal joint is at (0, 0.01, 0) in its proximal link: SPEC section 2, Example 1.
  - Contact point (0, 0.01, 0) in the distal link frame (paper Table II: x = (0, 1) cm), pad
    normal (0, 1, 0): given in the problem file, not here.
  - Mirror symmetry, positive angles curl BOTH fingers toward the centre line x = 0: right finger
    axes +z, left finger axes -z (SPEC section 2, Example 1).
  - Joint limits [deg]: proximal [0, 90], distal [-90, 45] (paper Table II), here in rad.
  - effort/velocity are placeholders (the paper gives torque limits of 0.1 N m in the problem
    file, not here).
-->
<robot name="planar_2f">
  <link name="palm"/>

  <!-- right finger -->
  <link name="right_proximal">
    <visual>
      <origin xyz="0 0.005 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.001" length="0.01"/></geometry>
    </visual>
    <!-- collision: the phalanx as a capsule of radius 1 mm (its visual cylinder) whose tip
         hemisphere ends at the contact point (0, 0.01, 0) of the distal links -->
    <collision>
      <origin xyz="0 0.0045 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.001" length="0.009"/></geometry>
    </collision>
  </link>
  <link name="right_distal">
    <visual>
      <origin xyz="0 0.005 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.001" length="0.01"/></geometry>
    </visual>
    <!-- collision: the phalanx as a capsule of radius 1 mm (its visual cylinder) whose tip
         hemisphere ends at the contact point (0, 0.01, 0) of the distal links -->
    <collision>
      <origin xyz="0 0.0045 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.001" length="0.009"/></geometry>
    </collision>
  </link>
  <joint name="right_proximal_joint" type="revolute">
    <parent link="palm"/>
    <child link="right_proximal"/>
    <origin xyz="0.01 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="1.5707963267948966" effort="0.1" velocity="1.0"/>
  </joint>
  <joint name="right_distal_joint" type="revolute">
    <parent link="right_proximal"/>
    <child link="right_distal"/>
    <origin xyz="0 0.01 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="0.7853981633974483" effort="0.1" velocity="1.0"/>
  </joint>

  <!-- left finger: mirror image of the right one (axes -z) -->
  <link name="left_proximal">
    <visual>
      <origin xyz="0 0.005 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.001" length="0.01"/></geometry>
    </visual>
    <!-- collision: the phalanx as a capsule of radius 1 mm (its visual cylinder) whose tip
         hemisphere ends at the contact point (0, 0.01, 0) of the distal links -->
    <collision>
      <origin xyz="0 0.0045 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.001" length="0.009"/></geometry>
    </collision>
  </link>
  <link name="left_distal">
    <visual>
      <origin xyz="0 0.005 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.001" length="0.01"/></geometry>
    </visual>
    <!-- collision: the phalanx as a capsule of radius 1 mm (its visual cylinder) whose tip
         hemisphere ends at the contact point (0, 0.01, 0) of the distal links -->
    <collision>
      <origin xyz="0 0.0045 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.001" length="0.009"/></geometry>
    </collision>
  </link>
  <joint name="left_proximal_joint" type="revolute">
    <parent link="palm"/>
    <child link="left_proximal"/>
    <origin xyz="-0.01 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="0" upper="1.5707963267948966" effort="0.1" velocity="1.0"/>
  </joint>
  <joint name="left_distal_joint" type="revolute">
    <parent link="left_proximal"/>
    <child link="left_distal"/>
    <origin xyz="0 0.01 0" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.5707963267948966" upper="0.7853981633974483" effort="0.1" velocity="1.0"/>
  </joint>
</robot>
