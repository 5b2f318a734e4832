# Ground truth from the simulator (debug/analysis only; a real driver does not publish it).
std_msgs/Header header
string[] joint_names
float64[] position_rad          # link angles q
float64[] velocity_rad_s        # link velocities
float64[] actuator_position_rad # actuator-side angles (before the compliance spring)
float64[] actuator_velocity_rad_s
float64[] hydraulic_torque_nm   # actuator torque from chamber pressures
float64[] spring_torque_nm      # torque through the compliance spring
float64[] spool                 # spool positions, normalised
float64[3] tip_pose             # x m, y m, theta rad
