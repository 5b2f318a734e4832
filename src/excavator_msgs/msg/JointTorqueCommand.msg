# Desired joint torques, osc_controller -> hardware_interface.
# header.stamp: time the command was computed.
std_msgs/Header header
# Stamp of the /joint_states message this command was computed from.
builtin_interfaces/Time state_stamp
string[] joint_names
# Desired joint torque, N m, same order as joint_names.
float64[] effort
