# Task-space tracking of the bucket tip, published by osc_controller every control cycle.
# Task axes: x (m, forward), y (m, up), theta (rad, bucket angle = sum of joint angles),
# in the boom-foot frame.
std_msgs/Header header
# Control mode in force: "hold", "none" (feedback only), "online", "cached".
string mode
# Time since the current goal started, s (0 when holding).
float64 time_from_start_s
float64[3] desired_pose      # x m, y m, theta rad
float64[3] desired_velocity  # m/s, m/s, rad/s
float64[3] actual_pose       # from measured joint angles
float64[3] actual_velocity   # from filtered joint velocities
float64[3] error             # desired_pose - actual_pose
string[] joint_names
float64[] effort_feedforward # N m: cached table or online model compensation
float64[] effort_feedback    # N m: task-space PD mapped to joints
float64[] effort_total       # N m: what was commanded
