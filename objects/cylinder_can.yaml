# A 330 ml drink can (66 mm diameter, 115 mm tall) as a rounded cylinder along z: a superquadric
# with ε2 = 1 (circular cross-section) and a small ε1 (flat caps with rounded rims; smaller is
# sharper).  The natural chart has its poles at the cap centres; the optimizer can switch to the
# x or y chart (pole_axis) for contacts there.
type: cylinder
semi_axes: [0.033, 0.033, 0.0575]   # (radius, radius, half length) [m]
exponents: [0.1, 1.0]               # the default for a cylinder; ε2 must be 1, ε1 in (0, 1)
