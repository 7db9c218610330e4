<?xml version="1.0"?>
<!--
  sah_3f: three fingers (thumb, index, middle) of the Schunk Anthropomorphic Hand (SAH), as used
  in Rosales et al., ICRA 2012, Example 2 (Table III), with the values reconstructed in kinegrasp
  SPEC.md section 2 "Example 2" (cross-checked there against cisst's robSAH forward kinematics).
  Kinematics only (the cylinders are rough visuals, no meshes), SI units: m, rad.

  Frames.  Palm frame: the fingers point along palm +z, the palm side (where the fingers flex and
  where the opposed thumb sits) is palm +x.  Every finger link frame sits at its joint axis (the
  joint axis is the link's z), with its phalanx along the link's +x: this is standard DH,
  T = Rz(theta) Tz(d) Tx(a) Rx(alpha), written as URDF joints whose origin is the previous DH row
  Tx(a) Rx(alpha) and whose axis is z.  All DH offsets d and joint-angle offsets are 0.

  Sources of the numbers:
  - DH rows per finger (SPEC section 2; cisst robSAHFinger, robDH::STANDARD): abduction
    (a = 0, alpha = +pi/2), proximal phalanx a = 0.0678, middle phalanx a = 0.030, distal phalanx
    a = 0.030.  The paper's Table III lists the same chain in modified DH with alpha = -pi/2.
    Sign check (tests/test_hand.py): with alpha = +pi/2 the fingers flex toward palm +x, the side
    the thumb opposes from.
  - Finger base frames in the palm (SPEC section 2 = paper Table III T21, T31 = cisst robSAH):
      index:  R = [[0, 0, 1], [0.035485, -0.999370, 0], [0.999370, 0.035485, 0]],
              t = (-0.0043, 0.040165, 0.14543)
      middle: R = [[0, 0, 1], [0, -1, 0], [1, 0, 0]], t = (-0.0043, 0, 0.14543)
              (the paper's value; cisst's robSAH has z = 0.15015 for the middle finger)
    The printed rotations are orthonormal to 1e-6 only; the rpy below are those of the nearest
    rotation (SVD projection), like cisst's VCT_NORMALIZE.
  - Thumb (SPEC section 2; paper Table III T11 = cisst robSAHThumb): base rotation joint about the
    palm z axis at t = (-0.003, 0.0271, 0), joint angle -q0, written as axis (0, 0, -1) with
    q0 in [0, 90 deg].  At q0 = 0 the thumb finger base sits at
      R = [[0, -1, 0], [0.57358, 0, -0.81915], [0.81915, 0, 0.57358]], t = (-0.009, 0.114, 0.097)
    in the palm (the paper omits this mounting transform; cisst has it).  Relative to the rotating
    thumb_base frame (identity rotation at q0 = 0) it is the same R (= rpy (0, -55 deg, 90 deg))
    and t - (-0.003, 0.0271, 0) = (-0.006, 0.0869, 0.097); it is folded into the origin of
    thumb_abd_joint (no extra fixed link).
  - Joint limits [deg] (SPEC section 2 = paper Table III): thumb base [0, 90], abduction [-15, 15],
    proximal [-4, 75], middle and the coupled distal [4, 75] (cisst: 5 deg lower limits).
  - Coupling: q_distal = q_middle in every finger (paper Table III: q_i3 = q_i4), URDF <mimic>.
  - Contact point (0.0295, 0, 0) in <finger>_distal (paper: (0, 29.5, 0) mm along the distal
    phalanx), outward pad normal (1, 0, 0): given in the problem file, not here.
  - effort/velocity are placeholders (the problem file gives the torque limits, 1.0 N m).

  Joint order (independent joints, as Pinocchio and K_q in SPEC section 2 expect):
  thumb_base, thumb_abd, thumb_prox, thumb_mid, index_abd, index_prox, index_mid,
  middle_abd, middle_prox, middle_mid.
-->
<robot name="sah_3f">
  <link name="palm">
    <visual>
      <origin xyz="-0.0043 0.02 0.07" rpy="0 0 0"/>
      <geometry><box size="0.02 0.08 0.14"/></geometry>
    </visual>
    <!-- collision: the palm box (20 x 80 x 140 mm) as four capsules of radius 10 mm -->
    <collision>
      <origin xyz="-0.0043 -0.01 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0043 0.01 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0043 0.03 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0043 0.05 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.12"/></geometry>
    </collision>
  </link>

  <!-- ===== thumb base rotation ===== -->
  <link name="thumb_base"/>
  <joint name="thumb_base_joint" type="revolute">
    <parent link="palm"/>
    <child link="thumb_base"/>
    <origin xyz="-0.003 0.0271 0" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="0" upper="1.5707963267948966" effort="1.0" velocity="1.0"/>
  </joint>

  <!-- ===== thumb finger ===== -->
  <link name="thumb_abduction"/>
  <link name="thumb_proximal">
    <visual>
      <origin xyz="0.0339 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.008" length="0.0678"/></geometry>
    </visual>
    <!-- collision: a capsule of radius 10 mm (the SAH's phalanges are about 20 mm thick) -->
    <collision>
      <origin xyz="0.0339 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.0678"/></geometry>
    </collision>
  </link>
  <link name="thumb_middle">
    <visual>
      <origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.008" length="0.03"/></geometry>
    </visual>
    <!-- collision: a capsule of radius 10 mm (the SAH's phalanges are about 20 mm thick) -->
    <collision>
      <origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.03"/></geometry>
    </collision>
  </link>
  <link name="thumb_distal">
    <visual>
      <origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.008" length="0.03"/></geometry>
    </visual>
    <!-- collision: a capsule of radius 10 mm (the SAH's phalanges are about 20 mm thick) -->
    <collision>
      <origin xyz="0.00975 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.0195"/></geometry>
    </collision>
  </link>
  <!-- thumb finger base relative to thumb_base: R_thumb, t = (-0.009, 0.114, 0.097) - (-0.003, 0.0271, 0) -->
  <joint name="thumb_abd_joint" type="revolute">
    <parent link="thumb_base"/>
    <child link="thumb_abduction"/>
    <origin xyz="-0.006 0.0869 0.097" rpy="0 -0.9599269968720723 1.5707963267948966"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.2617993877991494" upper="0.2617993877991494" effort="1.0" velocity="1.0"/>
  </joint>
  <!-- DH row 1 (a = 0, alpha = +pi/2, d = 0) -->
  <joint name="thumb_prox_joint" type="revolute">
    <parent link="thumb_abduction"/>
    <child link="thumb_proximal"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.06981317007977318" upper="1.3089969389957472" effort="1.0" velocity="1.0"/>
  </joint>
  <!-- DH row 2 (a = 0.0678, alpha = 0, d = 0): proximal phalanx -->
  <joint name="thumb_mid_joint" type="revolute">
    <parent link="thumb_proximal"/>
    <child link="thumb_middle"/>
    <origin xyz="0.0678 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.06981317007977318" upper="1.3089969389957472" effort="1.0" velocity="1.0"/>
  </joint>
  <!-- DH row 3 (a = 0.030, alpha = 0, d = 0): middle phalanx; distal joint coupled 1:1 -->
  <joint name="thumb_dist_joint" type="revolute">
    <parent link="thumb_middle"/>
    <child link="thumb_distal"/>
    <origin xyz="0.03 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.06981317007977318" upper="1.3089969389957472" effort="1.0" velocity="1.0"/>
    <mimic joint="thumb_mid_joint" multiplier="1" offset="0"/>
  </joint>

  <!-- ===== index finger ===== -->
  <link name="index_abduction"/>
  <link name="index_proximal">
    <visual>
      <origin xyz="0.0339 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.008" length="0.0678"/></geometry>
    </visual>
    <!-- collision: a capsule of radius 10 mm (the SAH's phalanges are about 20 mm thick) -->
    <collision>
      <origin xyz="0.0339 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.0678"/></geometry>
    </collision>
  </link>
  <link name="index_middle">
    <visual>
      <origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.008" length="0.03"/></geometry>
    </visual>
    <!-- collision: a capsule of radius 10 mm (the SAH's phalanges are about 20 mm thick) -->
    <collision>
      <origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.03"/></geometry>
    </collision>
  </link>
  <link name="index_distal">
    <visual>
      <origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.008" length="0.03"/></geometry>
    </visual>
    <!-- collision: a capsule of radius 10 mm (the SAH's phalanges are about 20 mm thick) -->
    <collision>
      <origin xyz="0.00975 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.0195"/></geometry>
    </collision>
  </link>
  <!-- index finger base in the palm: SPEC / paper T21 -->
  <joint name="index_abd_joint" type="revolute">
    <parent link="palm"/>
    <child link="index_abduction"/>
    <origin xyz="-0.0043 0.040165 0.14543" rpy="1.570796326794901 -1.535303868121888 1.5707963267948921"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.2617993877991494" upper="0.2617993877991494" effort="1.0" velocity="1.0"/>
  </joint>
  <!-- DH row 1 (a = 0, alpha = +pi/2, d = 0) -->
  <joint name="index_prox_joint" type="revolute">
    <parent link="index_abduction"/>
    <child link="index_proximal"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.06981317007977318" upper="1.3089969389957472" effort="1.0" velocity="1.0"/>
  </joint>
  <!-- DH row 2 (a = 0.0678, alpha = 0, d = 0): proximal phalanx -->
  <joint name="index_mid_joint" type="revolute">
    <parent link="index_proximal"/>
    <child link="index_middle"/>
    <origin xyz="0.0678 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.06981317007977318" upper="1.3089969389957472" effort="1.0" velocity="1.0"/>
  </joint>
  <!-- DH row 3 (a = 0.030, alpha = 0, d = 0): middle phalanx; distal joint coupled 1:1 -->
  <joint name="index_dist_joint" type="revolute">
    <parent link="index_middle"/>
    <child link="index_distal"/>
    <origin xyz="0.03 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.06981317007977318" upper="1.3089969389957472" effort="1.0" velocity="1.0"/>
    <mimic joint="index_mid_joint" multiplier="1" offset="0"/>
  </joint>

  <!-- ===== middle finger ===== -->
  <link name="middle_abduction"/>
  <link name="middle_proximal">
    <visual>
      <origin xyz="0.0339 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.008" length="0.0678"/></geometry>
    </visual>
    <!-- collision: a capsule of radius 10 mm (the SAH's phalanges are about 20 mm thick) -->
    <collision>
      <origin xyz="0.0339 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.0678"/></geometry>
    </collision>
  </link>
  <link name="middle_middle">
    <visual>
      <origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.008" length="0.03"/></geometry>
    </visual>
    <!-- collision: a capsule of radius 10 mm (the SAH's phalanges are about 20 mm thick) -->
    <collision>
      <origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.03"/></geometry>
    </collision>
  </link>
  <link name="middle_distal">
    <visual>
      <origin xyz="0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.008" length="0.03"/></geometry>
    </visual>
    <!-- collision: a capsule of radius 10 mm (the SAH's phalanges are about 20 mm thick) -->
    <collision>
      <origin xyz="0.00975 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.01" length="0.0195"/></geometry>
    </collision>
  </link>
  <!-- middle finger base in the palm: SPEC / paper T31 (cisst robSAH: z = 0.15015) -->
  <joint name="middle_abd_joint" type="revolute">
    <parent link="palm"/>
    <child link="middle_abduction"/>
    <origin xyz="-0.0043 0 0.14543" rpy="3.141592653589793 -1.5707963267948966 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.2617993877991494" upper="0.2617993877991494" effort="1.0" velocity="1.0"/>
  </joint>
  <!-- DH row 1 (a = 0, alpha = +pi/2, d = 0) -->
  <joint name="middle_prox_joint" type="revolute">
    <parent link="middle_abduction"/>
    <child link="middle_proximal"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.06981317007977318" upper="1.3089969389957472" effort="1.0" velocity="1.0"/>
  </joint>
  <!-- DH row 2 (a = 0.0678, alpha = 0, d = 0): proximal phalanx -->
  <joint name="middle_mid_joint" type="revolute">
    <parent link="middle_proximal"/>
    <child link="middle_middle"/>
    <origin xyz="0.0678 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.06981317007977318" upper="1.3089969389957472" effort="1.0" velocity="1.0"/>
  </joint>
  <!-- DH row 3 (a = 0.030, alpha = 0, d = 0): middle phalanx; distal joint coupled 1:1 -->
  <joint name="middle_dist_joint" type="revolute">
    <parent link="middle_middle"/>
    <child link="middle_distal"/>
    <origin xyz="0.03 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.06981317007977318" upper="1.3089969389957472" effort="1.0" velocity="1.0"/>
    <mimic joint="middle_mid_joint" multiplier="1" offset="0"/>
  </joint>
</robot>
