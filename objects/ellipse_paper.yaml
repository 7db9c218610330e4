# Paper Example 1 (Rosales et al. ICRA 2012, Table II): the planar ellipse
#   s(γ) = (0.8 cos γ, 0.7 sin γ) cm, γ ∈ [0, 2π),
# here in SI units [m].  Planar: the curve lies in the world xy-plane (z = 0).
type: ellipse
semi_axes: [0.008, 0.007]   # (a along x, b along y) [m]
