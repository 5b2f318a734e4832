# hardware_interface parameters for REAL TIME and for ANY DRIVER BUT valve_sim, applied after
# hardware_interface.yaml:
#   excavator_launch applies it when lockstep:=false, and with driver:=external also in lockstep;
#   by hand: hardware_interface --ros-args --params-file config/hardware_interface.yaml
#                                          --params-file config/hardware_interface_realtime.yaml
#
# THE VALVE-ROBUST INNER LOOP. hardware_interface.yaml's 100 Hz torque loop is tuned to
# valve_sim's first-order 45 Hz valve with no latency (lockstep and the offline experiments):
# that stiff loop is what the paper's E1 contrast needs (docs/model.md), and it holds with only
# 3 of the 27 valves of the class a machine has (first order 30/45/100 Hz, second order
# 40/60/100 Hz x zeta 0.5/0.9, each with 0/2/4 ms between reading and valve). In real time a
# reading's answer reaches the valve one sensor period (2 ms) or more late, and another
# driver's valve is not valve_sim's.
#
# k_t / 8 (loop bandwidth f_t = k_h k_t / 2 pi = 12.5 Hz on every joint) holds with all 27
# (linearised loop, `python bench/bench_linear_design.py --valves`: worst hold growth -0.82 1/s,
# cached loop -0.72; the former real-time k_t / 4 (25 Hz): 22 of 27, worst +13 1/s with a
# second-order 60 Hz zeta 0.5 valve + 4 ms). Offline, nonlinear, over four valves of the class
# (`python bench/bench_variants.py --machines default --valves nominal,2nd40z5lat4,lat4,1st30
# --quick --hw torque_loop_gain_rad_s_per_nm=6.545e-5,1.227e-4,5.61e-4`): cached 7.05-7.70 mm
# RMS, feedback only 29.8-30.3 mm (ratio 0.24-0.25), boom spool chatter holding 0.01-0.02
# (the stiff loop: 0.35). Its price: the loop's own damping 1/k_t stays in the chain, the
# cached error is ~7 mm instead of ~4.5 mm, and ONLINE compensation is unstable even with a
# matched model (linear +1.4 1/s): use cached or feedback-only modes with it; the paper's
# online-vs-cached contrast (E1) is a lockstep/valve_sim experiment.
#
# RETUNING for a valve outside the class: pick f_t so that 90 - phase_valve(f_t) -
# 360 f_t L >= 45 deg (L: latency reading -> valve, s) and set k_t = 2 pi f_t / k_h per joint
# (k_h = oil_stiffness_nm_rad); check it with bench_linear_design.py --valves (add the valve).
/**:
  ros__parameters:
    torque_loop_gain_rad_s_per_nm: [6.545e-5, 1.2271e-4, 5.61e-4]
