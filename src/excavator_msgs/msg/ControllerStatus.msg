# osc_controller status, ~10 Hz.
std_msgs/Header header
uint8 STATE_HOLD=0
uint8 STATE_FOLLOWING=1
uint8 STATE_FAULT=2
uint8 state
string mode                  # "hold", "none", "online", "cached"
string trajectory            # name of the active trajectory ("" when holding)
float64 progress             # 0..1 of the active trajectory
float64 rate_hz              # configured control rate, Hz
uint64 cycles                # control cycles since start
uint64 overruns              # cycles whose computation exceeded the period
float64 period_dev_p50_s     # |actual - nominal period|, s, over the last window
float64 period_dev_p99_s
float64 period_dev_max_s
string message
