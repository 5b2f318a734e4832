# The simulated machine (valve_sim's plant). It may differ from the controller's model
# (config/model.yaml): that is how the friction-mismatch experiments run.
# Units are in the key names; arrays are per joint (boom, arm, bucket), joint-equivalent
# (torques N m at the joint, angles rad) unless the key says otherwise.
#
# WHY THIS FRICTION REGIME (docs/model.md "The friction regime"): the paper's behaviours need friction that dominates
# inertia ("passive stability ... due to high friction") and, at once, a lightly damped ~3 Hz
# mode that caps feedback gains. Both hold when the friction sits on the ACTUATOR side of the
# compliance spring (piston seals, oil, valve flow losses) and the link side is damped only by
# the spring's own zeta. Values are set relative to the link-side inertia M_jj at the Fig. 11
# step pose (16.3/-52.3/-84.0 deg: M_jj = 231, 20.0, 1.35 kg m^2):
#   actuator inertia  I_a ~ 0.2 M_jj,  actuator viscous friction  b ~ 34 M_jj (1/s).
# A quick study (direct torque input, no sensing chain) found b ~ 50 M_jj. With our
# chain (0.1 deg encoders, 80 Hz velocity filter, 100 Hz inner torque loop, 45 Hz valves,
# 200 Hz controller) the margin of the online loop is set by b: its slowest oscillation (the
# boom on its 2.5 Hz compliance) has a small-signal growth rate (docs/model.md, "Online
# margin"; excavator_experiments prints it) of -0.45 / -0.28 1/s (decays) at 1.0x and
# +0.19 / +0.16 1/s (grows) at 1.1x, at the step and the excavation start poses. So 0.9x and
# 1.0x settle (also after a 10 cm step, issue 3), 1.1x diverges (E1), and feedback alone keeps
# a large lag error (E4). More b moves the boundary below 1.0x (b ~ 43 M_jj: +0.17 1/s
# matched), less moves 1.1x to the stable side (b ~ 32 M_jj: +0.02 1/s at 1.1x). The first
# tuning (30 Hz valve, 40 Hz torque loop, 50 Hz filter, b ~ 30 M_jj) left even the matched loop
# slowly unstable (+0.43 / +0.52 1/s), hidden on short runs by stiction. Coulomb levels are
# kept well below the literature's 10-30 % of load (they would dominate the cached error,
# which the simple viscous model cannot compensate); they still leave a steady-state error
# after a step (E5).
# Seal friction alone (reference/machine_parameters.md: 441/289/40 N m s/rad) is far lower; b
# here is the effective damping of a valve-controlled joint (flow-pressure coefficient), which
# is what a 10 % model error acts on. See docs/model.md for the study behind these numbers.
plant:
  machine_file: machine.yaml
  mass_scale: 1.0
  step_s: 2.0e-4                      # integration sub-step (LuGre + springs are stiff)
  initial_joint_deg: [16.4, -39.4, -67.0]   # excavation start pose (2.20, -0.30, -90 deg)
  actuator_inertia_kgm2: [46.2, 4.0, 0.27]  # 0.2 M_jj (see header)
  valve:
    bandwidth_hz: [45.0, 45.0, 45.0]        # S10: D661 full stroke 6.5 ms (S9 models 30 Hz)
    # 50 L/min rated (est; D66x-class servo valves span 20-100 L/min) / cap area / moment arm.
    # With 20 L/min (0.56/0.74/1.89 rad/s) the 10 cm step of Fig. 11 is flow-limited and no
    # compensation can make it faster; the excavation path stays below 40 % of these speeds.
    flow_gain_rad_s: [1.4, 1.85, 4.7]
  hydraulics:
    supply_pressure_pa: 18.0e6              # 180 bar (paper)
    return_pressure_pa: 0.5e6               # 5 bar back pressure (est)
    cap_area_m2: [2.827e-3, 2.376e-3, 1.963e-3]   # bores 60/55/50 mm (est, 1.5 t class)
    rod_area_m2: [1.865e-3, 1.414e-3, 1.257e-3]   # annulus with rods 35/35/30 mm
    moment_arm_m: [0.21, 0.19, 0.09]        # mean over the trajectory (machine_parameters.md)
    # Oil column k_h = 2 beta A^2 r^2 / V, beta ~ 7e8 Pa (oil with hoses), V = half stroke.
    oil_stiffness_nm_rad: [1.2e6, 6.4e5, 1.4e5]
  friction:
    model: lugre                            # viscous | stribeck | lugre | cylinder
    viscous_nm_s_rad: [7847.0, 680.0, 45.9]     # b ~ 34 M_jj (see header)
    coulomb_nm: [60.0, 20.0, 6.0]           # ~5 % of the boom's gravity load (see header)
    static_nm: [80.0, 26.6, 8.0]            # Fs/Fc = 1.33 (S7)
    stribeck_velocity_rad_s: [0.024, 0.026, 0.056]   # 5 mm/s at the cylinder (est)
    smoothing_velocity_rad_s: [1.0e-3, 1.0e-3, 1.0e-3]
    lugre_sigma0_nm_rad: [5.3e5, 3.6e5, 4.9e4]      # S8 structure: 1.2e7/1.0e7/6e6 N/m x r^2
    lugre_sigma1_nm_s_rad: [441.0, 361.0, 81.0]     # 1e4 N s/m x r^2
  compliance:
    enabled: true
    natural_frequency_hz: [2.5, 5.0, 5.0]   # paper
    damping_ratio: [0.25, 0.70, 0.25]       # paper
    reference_joint_deg: [16.3, -52.3, -84.0]
  sensors:
    encoder_counts_per_rad: [572.96, 572.96, 572.96]  # 0.1 deg per count: ~5 mm at the tip (paper)
    encoder_offset_counts: [0, 0, 0]
    encoder_sign: [1, 1, 1]
    pressure_noise_std_pa: 2.0e4            # 0.2 bar (est)
    seed: 1
