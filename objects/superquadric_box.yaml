# A small box with rounded edges, 60 × 40 × 30 mm: a superquadric with equal exponents
# ε1 = ε2 = 0.2 (ε → 0 is a sharp box, 1 the ellipsoid; smaller is sharper).  Exponents ≤ 1 keep
# the surface smooth (C²), so every derivative the optimizer uses is bounded; the tightest
# curvature is along the rounded edges.  See README.md for the parametrisation.
type: superquadric
semi_axes: [0.030, 0.020, 0.015]   # half of 60 × 40 × 30 mm [m]
exponents: [0.2, 0.2]              # (ε1 latitude / along z, ε2 cross-section in the xy-plane)
