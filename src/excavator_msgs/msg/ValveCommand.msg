# Normalised spool commands, hardware_interface -> valve driver (the driver boundary).
# header.stamp: time the command was computed (node clock; sim time in lockstep).
std_msgs/Header header
# Stamp of the SensorReading this command was computed from (latency, lockstep matching).
builtin_interfaces/Time sensor_stamp
# Joint names, same order as spool; each must be one the driver knows.
string[] joint_names
# Normalised spool position command, dimensionless, in [-1, 1]; 0 = neutral (no flow),
# positive = flow that increases the joint angle.
float64[] spool
