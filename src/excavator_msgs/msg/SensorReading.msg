# Raw sensor readings, valve driver -> hardware_interface (the driver boundary).
# header.stamp: sampling time (driver clock; sim time in lockstep).
std_msgs/Header header
# Monotonic sample counter, +1 per reading (gaps = lost readings).
uint64 sequence
string[] joint_names
# Link encoder counts, one per joint (counts; scale and offset are calibration, see config).
int32[] encoder_counts
# Cylinder chamber pressures, Pa (absolute to tank): A = cap (piston) side, B = rod side.
float64[] pressure_a_pa
float64[] pressure_b_pa
