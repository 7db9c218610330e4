# Example 1 with finger volumes (docs/volumes.md): configs/example1.yaml plus hand.geometry.
# Paper Example 1 (Rosales, Suárez, Gabiccini, Bicchi, ICRA 2012, Table II): a planar two-finger
# hand grasping an ellipse.  Every value is SI (m, rad, N, N·m, N/m, N·m/rad); the paper's
# units and their conversion are given next to each value (SPEC §2, "Example 1").
schema: 1
name: example1-volumes
planar: true                      # Table II: a planar problem (xy-plane, joint axes ±z)

hand:
  # Two fingers, two revolute joints each (m = 4); phalanges 1 cm = 0.01 m; finger anchors
  # T11, T21 at x = ±1 cm = ±0.01 m (Table II a), "Finger anchors"); joint limits
  # proximal [0, 90] deg, distal [-90, 45] deg (Table II a)) live in the URDF.
  urdf: ../hands/planar_2f.urdf
  palm_link: palm
  # Finger volumes (docs/volumes.md): the URDF's collision capsules, kept clear of the object
  # and of each other.
  geometry: urdf
  # Table II b): K_q = blkdiag(1, 1, 1, 1) "N/rad", read as N·cm/rad (the torque unit of the
  # table is N·cm): 1 N·cm/rad = 0.01 N·m/rad, the same for all four joints.
  stiffness: 0.01                 # [N·m/rad]
  # Table II a): τ^min = 1 N·cm = 0.01 N·m, τ^max = 10 N·cm = 0.1 N·m, every joint.
  # CHANGED: τ^l = 0.006 N·m instead of the table's 0.01 N·m.  Under this model no grasp has
  # min_j |τ_j| above about 0.008 N·m (friction cone, reach and non-penetration bind; README,
  # "The paper's examples"), so the tabulated bound is infeasible: configs/example1_paper.yaml
  # keeps it and kinegrasp reports it infeasible with a diagnosis.  0.008 is the edge (51 of
  # 64 restarts find a grasp there, none at 0.0085); 0.006 solves with 63 of 64.
  # CHANGED for the volumes (docs/volumes.md, "Example 1"): τ^l = 0.001 N·m instead of
  # example1.yaml's 0.006.  With 1 mm phalanges the fingertips roll on their tip spheres
  # (below); at τ^l = 0.006 only 2 of 8 restarts balance clear of the ellipse, at 0.001 7 of 8.
  torque_limits:
    lower: 0.001                  # [N·m] (table: 0.01; example1.yaml: 0.006)
    upper: 0.1                    # [N·m]
  fingers:
    # Table II a): contact point x = (0, 1) cm in the distal link frame = (0, 0.01) m, the tip
    # of the distal phalanx (the link's +y).  CHANGED for the volumes: the contact rolls on the
    # distal capsule's tip sphere (centre 9 mm along the phalanx, radius 1 mm, whose pole is
    # the paper's contact point; docs/volumes.md, "Contact on a fingertip sphere").  A fixed
    # contact point at the pole makes a clear fingertip point within ~18° of the surface
    # normal, and the pinch then needs μ ≈ 0.86.  The pad normal (0, 1, 0) is only used with
    # normal alignment, which Example 1 does not use (b_c = 1).
    - {name: right, link: right_distal, contact_sphere: {centre: [0, 0.009, 0], radius: 0.001},
       contact_normal: [0, 1, 0]}
    - {name: left, link: left_distal, contact_sphere: {centre: [0, 0.009, 0], radius: 0.001},
       contact_normal: [0, 1, 0]}

object:
  # Table II a), "Regions": s(γ) = (0.8 cos γ, 0.7 sin γ) cm -> semi-axes 0.008 × 0.007 m,
  # γ ∈ [0, 2π]: the whole boundary (regions: null below).
  type: ellipse
  semi_axes: [0.008, 0.007]       # [m]

contacts:
  model: PCWF                     # Table II b): "Friction (PCWF)"
  friction: 0.5                   # Table II b): μ = 0.5 (dimensionless)
  # Table II b): K̃ = blkdiag(1, 1) N/cm = 100 N/m normal and tangential (planar PCWF, h = 2).
  stiffness: [100, 100]           # [N/m] [k_n, k_t]
  normal_alignment: false         # Example 1 has no normal alignment (b_c = 1, n_s = 6)
  regions: null                   # Table II a): γ_c ∈ [0, 2π] for both contacts

objective: joint_energy           # paper eq. (19), minimum joint effort

solver:
  method: slsqp
  restarts: 64                    # the paper shows two random starts (Fig. 4); we run more
  seed: 0

output:
  path: ../results/example1.h5
