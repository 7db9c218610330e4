# Example 2, robust (docs/robustness.md): configs/example2_volumes.yaml (finger volumes, contact
# on the distal capsules' tip spheres) with the robust preset: a friction margin of 0.2, the
# push of `kinegrasp simulate` as six loads the grasp must carry, and a stable grasp stiffness.
# The paper's model of this problem (configs/example2.yaml) stores only grasps whose contacts
# use all of μ and whose equilibria are unstable: none of them holds in the replay.
# Paper Example 2 (Rosales, Suárez, Gabiccini, Bicchi, ICRA 2012, Table III): three fingers
# (thumb, index, middle) of the Schunk Anthropomorphic Hand (SAH) grasping an ellipsoid.
# Every value is SI (m, rad, N, N·m, N/m, N·m/rad).  Table III is partly garbled; the values
# are those reconstructed in SPEC §2 "Example 2", with the paper's units and the conversion
# next to each value.
schema: 1
name: example2-robust-sah-ellipsoid
planar: false

hand:
  # Kinematics (Table III a): finger anchors T11, T21, T31 and DH rows (printed [cm], read as
  # mm: phalanges 67.8, 30, 30 mm), the q_i3 = q_i4 coupling and the joint limits [deg]
  # (thumb base [0, 90], abduction [-15, 15], proximal [-4, 75], middle [4, 75]) are in the
  # URDF, in m and rad.  m = 10 independent joints.
  urdf: ../hands/sah_3f.urdf
  palm_link: palm
  # Finger volumes (docs/volumes.md): the URDF's collision capsules, kept clear of the object
  # and of each other.
  geometry: urdf
  # Table III b): K_q = 100·blkdiag(4, 3, 2, 1, 3, 2, 1, 3, 2, 1), printed "[N/rad]", read as
  # N·mm/rad (SPEC §2) = (0.4, 0.3, 0.2, 0.1 | 0.3, 0.2, 0.1 | 0.3, 0.2, 0.1) N·m/rad, in the URDF's
  # independent-joint order (thumb base, abd, prox, mid | index abd, prox, mid |
  # middle abd, prox, mid).
  stiffness: [0.4, 0.3, 0.2, 0.1, 0.3, 0.2, 0.1, 0.3, 0.2, 0.1]   # [N·m/rad]
  # Table III a): τ^min = 10 N·mm = 0.01 N·m, τ^max = 1000 N·mm = 1.0 N·m, every joint
  # (printed as N·cm in the paper; SPEC §2 reads them as N·mm).
  torque_limits:
    lower: 0.01                   # [N·m]
    upper: 1.0                    # [N·m]
  fingers:
    # Table III a): contact point x = (0, 29.5, 0) (printed [cm], read as mm, SPEC §2) in a
    # distal frame whose y runs along the phalanx = 0.0295 m along the distal phalanx; in this
    # URDF (standard DH) the phalanx runs along the link's +x.  CHANGED for the volumes: the
    # contact rolls on the distal capsule's tip sphere (centre 19.5 mm along the phalanx,
    # radius 10 mm, whose pole is the paper's contact point; docs/volumes.md, "Contact on a
    # fingertip sphere").  With the fixed point at the pole and normal alignment no restart
    # balanced with the fingers 20 mm thick and clear of each other (0 of 64).  The outward pad
    # normal (along the phalanx, out of the tip) keeps the contact on the tip's hemisphere.
    - {name: thumb, link: thumb_distal, contact_sphere: {centre: [0.0195, 0, 0], radius: 0.01},
       contact_normal: [1, 0, 0]}
    - {name: index, link: index_distal, contact_sphere: {centre: [0.0195, 0, 0], radius: 0.01},
       contact_normal: [1, 0, 0]}
    - {name: middle, link: middle_distal, contact_sphere: {centre: [0.0195, 0, 0], radius: 0.01},
       contact_normal: [1, 0, 0]}

object:
  # Table III a), "Regions": s(γ) = (60 cos γ1 sin γ2, 40 sin γ1 sin γ2, 20 cos γ2) (printed
  # [cm], read as mm, SPEC §2) -> semi-axes (0.060, 0.040, 0.020) m; γ1 ∈ [0, 2π], γ2 ∈ [0, π]: the whole surface.
  type: ellipsoid
  semi_axes: [0.060, 0.040, 0.020]   # [m]

contacts:
  model: PCWF                     # Table III b): "Friction (PCWF)"
  # CHANGED: μ = 0.45 instead of the table's 0.25.  With normal alignment every force lies within
  # atan(μ) of its distal phalanx, and no reachable contact geometry of the SAH on this
  # ellipsoid balances three pushing fingers with less than μ ≈ 0.38 (README, "The paper's
  # examples"); lowering τ^l cannot help.  configs/example2_paper.yaml keeps 0.25 and is
  # reported infeasible with the friction the geometry needs.  0.45 leaves a margin over 0.38.
  friction: 0.45                  # (table: 0.25)
  # Table III b): K̃ = blkdiag(5, 5, 5) N/mm (printed N/cm; SPEC §2) = 5000 N/m, normal and
  # both tangents.
  stiffness: [5000, 5000, 5000]   # [N/m] [k_n, k_t, k_t]
  normal_alignment: true          # paper §IV: "the normal vectors must be aligned", b_c = 1, n_s = 11
  regions: null                   # Table III a): the whole surface for every contact

objective: joint_energy           # paper eq. (19), minimum joint effort
# The robust preset (docs/robustness.md): contacts.friction_margin 0.2, contacts.stability_margin
# 0 and loads [{push: 0.5}] unless given.
robust: true

solver:
  method: slsqp
  restarts: 64
  seed: 0

output:
  path: ../results/example2_robust.h5
