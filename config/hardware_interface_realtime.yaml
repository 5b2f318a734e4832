# hardware_interface parameters for REAL TIME, applied after hardware_interface.yaml
#   (excavator_launch applies it when lockstep:=false;
#    hardware_interface --ros-args --params-file config/hardware_interface.yaml
#                                   --params-file config/hardware_interface_realtime.yaml)
#
# In real time a reading's valve command reaches the valves one sensor period (2 ms) or more
# after the reading (the driver applies it at its next step; DDS and scheduling add to that),
# while lockstep and the offline experiments have no such delay. The 100 Hz inner torque loop
# of hardware_interface.yaml is tuned to the zero-delay case (docs/model.md, "Online margin");
# with the real-time delay it rings at 25-35 Hz (measured here: the loop monitor latched "loop
# oscillating: 'arm' swings 0.46-0.49 rad/s RMS" within a second of the hold, with the nodes
# in separate processes and with the driver side in one process alike). A 4x softer loop
# (25 Hz: k_t / 4) holds in real time. Its price: the extra damping of the softer loop
# (1 / k_t) masks a 10 % friction error, so the paper's online-instability contrast (E1) does
# not appear with it (docs/model.md, helper study of the valve variants: growth rates
# -1.18 / -0.56 1/s at model friction 1.0x / 1.1x). Use lockstep for the paper's experiments.
/**:
  ros__parameters:
    torque_loop_gain_rad_s_per_nm: [1.309e-4, 2.454e-4, 1.122e-3]
