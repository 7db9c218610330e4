# A sphere of radius 40 mm (80 mm diameter, about a tennis ball to an orange): a sphere is given by
# its radius three times.  Every pole-axis chart (x, y or z) describes it exactly.
type: sphere
semi_axes: [0.04, 0.04, 0.04]   # [m]
