# Paper Example 2 (Rosales et al. ICRA 2012, Table III): the ellipsoid grasped by the SAH,
# semi-axes 60 × 40 × 20 mm, whole surface as the contact region.  The paper parametrises it by
# (longitude γ1, colatitude γ2); kinegrasp uses γ = (latitude η, longitude ω) = (π/2 − γ2, γ1).
type: ellipsoid
semi_axes: [0.060, 0.040, 0.020]   # (a, b, c) along world (x, y, z) [m]
