# Imitable ranges of THIS robot, derived by `mannequin coverage --derive`
# (mannequin.planning.coverage.derive_ranges): the skin predicted at the rest pose, at the joint
# limits, with each region's actuators at their upper limit, at random corners of the joint box and
# at random points inside it,
# carried onto the average body and measured; a range is the smallest to the largest value measured.
# The checks (measurement targets, the planner's out-of-range warning, coverage) use these ranges;
# table_i is the paper's Table I (its robot), kept for comparison. Metres; shoulder_slope radians.
# Regenerate after `mannequin design` or a change of the predictor.
derived_by: mannequin coverage --derive
fidelity: laplacian
samples: 57
measured: 57
imitable_ranges:
  neck_circumference: [0.305819, 0.379735]
  chest_circumference: [0.765494, 1.151605]
  shoulder_width: [0.370603, 0.593344]
  shoulder_thickness: [0.177849, 0.211647]
  arm_circumference: [0.237087, 0.27406]
  shoulder_slope: [0.201006, 0.511449]
rest_measurements: {shoulder_width: 0.409072, shoulder_slope: 0.373754, shoulder_thickness: 0.197753, neck_circumference: 0.343053,
  arm_circumference: 0.254698, chest_circumference: 0.815282}
table_i:
  neck_circumference: [0.31, 0.42]
  chest_circumference: [0.81, 1.04]
  shoulder_width: [0.32, 0.46]
  shoulder_thickness: [0.19, 0.23]
  arm_circumference: [0.285, 0.35]
  shoulder_slope: [0.0, 0.610865]
notes: []
