# One waypoint of a task-space trajectory (tip pose at a time).
float64 time_from_start_s
float64 x_m
float64 y_m
float64 theta_rad
