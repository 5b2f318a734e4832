# Short, small move for fast tests: 3 cm in +x over 1.5 s, then a 0.5 s hold (2 s total).
# Format: see excavation.yaml. Pose is near the step pose of step_x.yaml, well inside limits.
name: hold_test
description: 3 cm minimum-jerk move in x, 2 s in total (fast tests).
type: waypoints
theta_unit: deg
waypoints:
  - {t: 0.0, x: 1.90, y: -0.40, theta: -120.0}
  - {t: 1.5, x: 1.93, y: -0.40, theta: -120.0}
  - {t: 2.0, x: 1.93, y: -0.40, theta: -120.0}
