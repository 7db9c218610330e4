# A 330 ml drink can (66 mm diameter, 115 mm tall) as a rounded cylinder along z: a superquadric
# with ε2 = 1 (circular cross-section) and ε1 = rounding (flat caps with rounded rims; smaller
# is sharper).  The natural chart has its poles at the cap centres; the optimizer can switch to
# the x or y chart (pole_axis) for contacts there.
type: cylinder
radius: 0.033        # [m]
half_length: 0.0575  # [m]
rounding: 0.1        # ε1 in (0, 1]; 0.1 is the default
