# Reference excavation trajectory (paper Fig. 10; machine_parameters.md section 3, exactly).
#
# Trajectory file format (read by excavator_control.core.trajectory.load_trajectory):
#   name          required, [A-Za-z0-9_.-]; used in feedforward table file names
#   description   optional free text
#   format_version optional, 1
#   type          required: waypoints | step
#   theta_unit    required: deg | rad, applies to every theta below
#   waypoints     (type waypoints) list of {t, x, y, theta}: t in s from the trajectory start,
#                 strictly increasing, >= 0; x, y in m (boom-foot pin frame, x forward, y up);
#                 theta = alpha + beta + gamma, the bucket tip orientation, in theta_unit.
#                 Segments are minimum-jerk (quintic) with zero velocity and acceleration at
#                 every waypoint; two equal consecutive waypoints hold the pose.
#   start, end, t_step, duration   (type step) see step_x.yaml
# Unknown, missing or duplicate keys, non-numbers and non-finite values are refused.
# Note: YAML reads 1e3 as a string; write 1.0e3. Tables match a trajectory by its content hash
# (times and poses only), so comments, formatting and the name do not invalidate them.
#
# Joint values at the waypoints (elbow down, deg, alpha/beta/gamma): 16.4/-39.4/-67.0,
# 6.8/-47.5/-59.3, 9.3/-77.3/-52.0, 13.8/-87.2/-76.6, 25.7/-92.2/-93.5. Peak joint rates
# ~11/22/23 deg/s; all samples within joint limits.
name: excavation
description: >-
  Digging pass: start, hold, penetrate, drag, curl, lift, hold; theta from -90 to -160 deg.
type: waypoints
theta_unit: deg
waypoints:
  - {t: 0.0, x: 2.20, y: -0.30, theta: -90.0}    # start
  - {t: 1.0, x: 2.20, y: -0.30, theta: -90.0}    # hold
  - {t: 3.5, x: 2.05, y: -0.75, theta: -100.0}   # penetrate
  - {t: 6.0, x: 1.60, y: -0.85, theta: -120.0}   # drag
  - {t: 8.0, x: 1.35, y: -0.60, theta: -150.0}   # curl
  - {t: 10.0, x: 1.30, y: -0.20, theta: -160.0}  # lift
  - {t: 12.0, x: 1.30, y: -0.20, theta: -160.0}  # hold
