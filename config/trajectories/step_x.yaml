# 10 cm step of the bucket tip in +x (paper Fig. 11; machine_parameters.md section 3).
#
# Step trajectory format (excavator_control.core.trajectory; see excavation.yaml for the
# common keys name, description, format_version, type, theta_unit):
#   start     {x, y, theta}: pose held for t < t_step (m, m, theta_unit)
#   end       {x, y, theta}: pose from t = t_step on, and after duration
#   t_step    s, 0 <= t_step < duration
#   duration  s, end time of the trajectory (the settle window after the step)
# The position jumps at t_step (sample(t_step) is already `end`); velocity and acceleration
# are zero everywhere, so feasibility checks both poses but no speed across the jump.
#
# Joints (elbow down, deg, alpha/beta/gamma): start 16.3/-52.3/-84.0, end 11.8/-37.8/-94.0;
# both within limits (arm limit -29.2 deg leaves 8.6 deg at the end pose).
name: step_x
description: 10 cm step in x at t = 1 s from (1.90, -0.40, -120 deg), 5 s to settle.
type: step
theta_unit: deg
start: {x: 1.90, y: -0.40, theta: -120.0}
end: {x: 2.00, y: -0.40, theta: -120.0}
t_step: 1.0
duration: 6.0
