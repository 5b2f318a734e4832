# hardware_interface parameters:
#   hardware_interface --ros-args --params-file config/hardware_interface.yaml [-p lockstep:=true]
# Keys = fields of excavator_control.core.hardware.HardwareParams (calibration, torque loop,
# limits, watchdog) + excavator_control.nodes.hardware_interface.HardwareInterfaceParams (node);
# tests check that they match, and that the calibration matches config/plant.yaml (the
# simulated machine) and the limits config/machine.yaml. On a real machine the calibration
# block comes from the machine's own encoders, cylinders and valves instead.
# Complete file: every parameter must be set here (a missing, unknown, duplicate or malformed
# key stops the node naming this file and the key); -p name:=value overrides on top.
/**:
  ros__parameters:
    # Joint order of /joint_states and /valve/command (the driver may use any order).
    joint_names: [boom, arm, bucket]

    # --- calibration (= plant.yaml sensors / hydraulics / valve) ------------------------------
    # q [rad] = sign * (counts - offset) / counts_per_rad. 572.96 counts/rad = 0.1 deg per
    # count, ~5 mm at the tip (paper).
    encoder_counts_per_rad: [572.96, 572.96, 572.96]
    encoder_offset_counts: [0, 0, 0]
    encoder_sign: [1, 1, 1]
    # Cylinders, joint-equivalent: tau [N m] = (p_a A_cap - p_b A_rod) r.
    # Bores 60/55/50 mm, rods 35/35/30 mm (est, 1.5 t class); mean moment arms (machine_parameters.md).
    cap_area_m2: [2.827e-3, 2.376e-3, 1.963e-3]
    rod_area_m2: [1.865e-3, 1.414e-3, 1.257e-3]
    moment_arm_m: [0.21, 0.19, 0.09]
    # Valve flow gain k_q: joint speed at full spool, no load, rad/s (= plant.yaml valve:
    # 50 L/min rated / cap area / moment arm).
    flow_gain_rad_s: [1.4, 1.85, 4.7]

    # --- inner torque loop (paper footnote 1) ---------------------------------------------------
    # u = (qd + k_t (tau_d - tau_h)) / k_q. With the oil column dtau_h/dt = k_h (k_q u - qd),
    # the loop (valve ignored) has bandwidth k_h k_t: 1.2e6 x 5.236e-4 = 628 rad/s (100 Hz) on
    # every joint (k_h = 1.2e6 / 6.4e5 / 1.4e5 N m/rad, plant.yaml); with the 45 Hz valve the
    # measured torque step response has a ~2 ms rise (t63). qd is the flow feedforward: the
    # tracking filter's link velocity (flow_observer: false) or the 2 Hz observer's actuator
    # velocity (true). Why so fast: with the link velocity fed forward, a softer loop lets it
    # pump the boom's 2.5 Hz compliance mode (40 Hz left the matched online loop unstable);
    # with the observers, a softer loop turns any flow the feedforward misses into damping
    # 1/k_t that covers a 10 % friction error (25 Hz: the 1.1x online loop decays, -0.56 1/s,
    # docs/model.md), i.e. the paper's E1 contrast needs it.
    # WHAT THE DEFAULT NEEDS from the valves: loop gain k_h k_t G_v(s) e^(-s L) / s crosses
    # over at 100 Hz; with a first-order 45 Hz valve the phase margin is ~24 deg, and each ms
    # of latency L between this node's output and the valve costs 36 deg at 100 Hz. So: a
    # first-order valve of >= 45 Hz (or a second-order one well above 100 Hz) and < ~0.5 ms of
    # latency (lockstep, or this node next to the valve driver). A second-order 40-60 Hz valve
    # or 2-8 ms of latency makes it ring or oscillate at full spool (measured offline with the
    # tracking filter: 2 ms raises the boom's spool chatter from 0.14 to 0.34).
    # RETUNING beyond that: pick the loop bandwidth f_t = k_h k_t / (2 pi) so that
    # 90 - phase_valve(f_t) - 360 f_t L >= 45 deg (e.g. 40 Hz zeta 0.5 second-order valve +
    # 4 ms: f_t ~ 12 Hz) and set k_t = 2 pi f_t / k_h per joint (a phase-margin estimate, not
    # yet verified offline on the hold and the cached mode); the online mode's sensitivity to
    # friction error then drops (see above).
    torque_loop_gain_rad_s_per_nm: [5.236e-4, 9.817e-4, 4.488e-3]
    # Velocity estimate from the encoders: 2nd-order tracking filter, Hz and damping ratio.
    # 80 Hz: ~3 ms group delay; 0.1 deg counts at 500 Hz make the estimate (and the spool)
    # noisier the higher it goes. 50 Hz keeps the matched online margin but leaves 1.1x excess
    # friction compensation barely growing (+0.07 / +0.04 1/s, docs/model.md): E1 needs more.
    velocity_filter_hz: 80.0
    velocity_filter_damping: 0.8
    # Velocity estimator: false = the tracking filter above (the encoders alone; its velocity is
    # both the published joint velocity and the flow feedforward); true = (core/hardware.py
    # FlowObserver: a per-joint Kalman filter on the encoder angle, measurement noise the
    # quantisation Delta^2/12 plus the pressure noise over k_h, driven by the flow balance of
    # valve and oil column, omega_a = k_q x_s - (dtau_h/dt)/k_h, with x_s modelled from the
    # commands sent; its drift state absorbs flow-gain error, leakage, spring deflection).
    flow_observer: false
    # flow_observer only: the oil columns' k_h (= plant.yaml hydraulics), N m/rad.
    oil_stiffness_nm_rad: [1.2e+6, 6.4e+5, 1.4e+5]
    # flow_observer only: the valves as declared (first order), Hz, and the delay from this
    # node's output to the valve, s. The observer's spool model; a slower or second-order valve
    # shows up as flow-model error the drift state absorbs below the observer bandwidth.
    valve_bandwidth_hz: [45.0, 45.0, 45.0]
    valve_latency_s: 0.0
    # flow_observer only: crossover of the published velocity's observer, Hz (above the
    # compliance modes: the controller sees the LINK's motion below it), and of the flow
    # feedforward's observer (below the modes: the feedforward is the ACTUATOR's velocity, the
    # link's swing on its spring is not fed forward as flow). Process noise q = w^4 R dt.
    observer_bandwidth_hz: [10.0, 10.0, 10.0]
    feedforward_observer_bandwidth_hz: [2.0, 2.0, 2.0]
    # flow_observer only: chamber pressure transducer noise (std), Pa (= plant.yaml sensors).
    pressure_noise_std_pa: 2.0e+4

    # --- output limits ----------------------------------------------------------------------------
    # |u| <= spool_limit (normalised spool; 1 = fully open).
    spool_limit: 1.0
    # |du/dt| <= spool_rate_limit_per_s, 1/s (full stroke in 10 ms, about the valve's own).
    spool_rate_limit_per_s: 200.0
    # Joint limits, deg (= machine.yaml); within soft_limit_margin_deg of a limit commands
    # that push further out are zeroed.
    joint_lower_deg: [-27.1, -148.1, -164.2]
    joint_upper_deg: [62.6, -29.2, 44.9]
    soft_limit_margin_deg: 1.0
    # Torque commands are saturated to effort_limit_nm (= machine.yaml joint_effort_limit_nm:
    # 180 bar x cap area x moment arm), N m; beyond reject_effort_nm they are nonsense and
    # rejected.
    effort_limit_nm: [10690.0, 8130.0, 3180.0]
    reject_effort_nm: 1.0e+5

    # --- safety ---------------------------------------------------------------------------------
    # No valid JointTorqueCommand for this long -> spool neutral (a HOLD: counted as
    # watchdog_holds on /diagnostics, the inner loop stops acting on the old torque; a fresh
    # command resumes it, the spool ramping from neutral at the rate limit). s; 4 periods of the
    # 200 Hz controller. A killed or frozen controller's valves are neutral this soon after its
    # last command; a late one (a stall of a loaded machine) costs a short neutral stretch.
    watchdog_timeout_s: 0.020
    # No valid JointTorqueCommand for this long -> a LATCHED fault (neutral until the ~/reset
    # service, std_srvs/Trigger): the controller is gone, not just late. s; >= watchdog_timeout_s.
    # Measured on this 2-core machine in real time (docs/faults.md "Watchdog"): gaps between
    # torque commands reach 40-80 ms under load, ~300 ms when it is saturated; a 50 ms latch
    # latched spurious faults every few seconds at load 9-11, and a 20 ms one would latch on
    # every gap above 20 ms (11-12 per 10 s at load 8): safety turned into unavailability.
    watchdog_latch_s: 0.100
    # Torque commands must have flowed this long without a gap > watchdog_latch_s before the
    # spools move and the watchdog can latch; until then the output stays neutral and a gap
    # only restarts the count (the whole graph starting on 2 cores stalls the first second:
    # without this, start-up latched spurious faults). Also after every reset. s.
    watchdog_arm_s: 0.5
    # No SensorReading for this long (node clock; realtime) -> spool neutral, ERROR "sensor
    # timeout" on /diagnostics, neutral ValveCommands every check period. s; 25 sensor periods.
    sensor_timeout_s: 0.050

    # --- node -------------------------------------------------------------------------------------
    # Lockstep with valve_sim (time_mode: lockstep; run with use_sim_time: true): answer each
    # reading once the controller has answered its joint state.
    lockstep: false
    # Lockstep: wall time to wait for the controller's answer before answering anyway, s.
    lockstep_wait_s: 0.5
    # Lockstep, at start-up: while no node has published /joint_torque_command yet, hold the
    # first reading (the simulator waits with it) up to this much WALL time for a controller,
    # s; then, or once one has been seen, readings are answered at once while none publishes
    # (sim + hardware_interface alone). 0 = answer at once from the start.
    lockstep_controller_wait_s: 10.0
    # Lockstep: no reading for this much WALL time = sensor timeout, s (> lockstep_wait_s).
    lockstep_sensor_timeout_s: 2.0
    # Watchdog / sensor-timeout check rate (wall clock), Hz; also the rate of the neutral
    # ValveCommands while the sensors are stale. In real time, while readings arrive (the last
    # less than a check period ago), the check runs every sensor_timeout_s instead (the reading
    # path runs the watchdog on every reading): a stopped stream is still seen within
    # sensor_timeout_s + one check period.
    check_rate_hz: 100.0
    # /diagnostics rate (wall clock), Hz.
    diagnostics_rate_hz: 2.0

    # --- fail-safe checks (core/safety.py): a fault latches like the watchdog's ----------------
    # Joint speed limits (= machine.yaml joint_velocity_limit_rad_s), rad/s; an estimated
    # speed above limit x overspeed_factor latches "overspeed".
    joint_velocity_limit_rad_s: [1.4, 1.85, 4.7]
    overspeed_factor: 1.1
    # Speed governor (not a fault): from this fraction of a joint's speed limit the spool that
    # drives the joint faster is scaled down, to neutral at the limit (a step goal asks the
    # arm for more than it may do; the valves keep it under the limit instead of the overspeed
    # check latching). 1 = off.
    speed_governor_fraction: 0.9
    # Readings whose angles lie beyond the joint limits by more than this are implausible
    # (an encoder at int32 min/max), rejected and never acted on, deg.
    joint_range_margin_deg: 5.0
    # Plausible chamber pressures, Pa: about 0 to the 180 bar supply, plus a margin.
    pressure_min_pa: -1.0e+6
    pressure_max_pa: 2.1e+7
    # realtime: readings and torque commands (header and state_stamp) stamped further than
    # this from the node's clock, past or future, are rejected, s.
    stamp_tolerance_s: 0.1
    # The driver's sensor rate, Hz (0 = no rate check); while the spools move, readings at
    # less than min_sensor_rate_fraction of it over rate_window_s latch "loop degraded".
    expected_sensor_rate_hz: 500.0
    min_sensor_rate_fraction: 0.25
    rate_window_s: 0.5
    # ... and so does a median latency reading -> valve command above this over the window,
    # s (0 = no check): the inner loop's stability depends on it (docs/model.md).
    max_answer_latency_s: 0.02
    # Oscillation: at least oscillation_min_reversals reversals of a joint's estimated
    # velocity about its mean with an RMS swing above oscillation_speed_fraction of its speed
    # limit within oscillation_window_s latch "loop oscillating" (a motion has a steady
    # velocity, an unstable loop swings the joint. 0.5: the start-up ring of the light bucket,
    # ~0.4 rad/s, and the online step's transient on the arm in lockstep, 0.56 rad/s RMS at
    # ~16 Hz, stay below it; the real-time 100 Hz loop's arm oscillation did not, at 0.46-0.49:
    # overspeed catches what grows further). The spool is not judged: the inner loop's quantisation chatter
    # swings it +-1 at ~46 Hz while the piston moves hundredths of a mm (docs/model.md).
    oscillation_window_s: 0.25
    oscillation_min_reversals: 8
    oscillation_speed_fraction: 0.5

    # --- real-time deployment (nodes/realtime.py, docs/deployment.md) ---------------------------
    # rclpy executor: events (EventsExecutor: about half the CPU per message, lower latency)
    # or single (SingleThreadedExecutor). EXCAVATOR_EXECUTOR=events|single overrides it.
    executor: events
    # SCHED_FIFO priority 1-99 of the process's threads in real time (0 = normal scheduling;
    # never applied in lockstep). Give the valve driver the same priority (docs/deployment.md).
    # Needs CAP_SYS_NICE or an RLIMIT_RTPRIO; refused -> one warning, normal scheduling.
    thread_priority: 0
    # mlockall: no page faults in the loop (needs CAP_IPC_LOCK or RLIMIT_MEMLOCK).
    lock_memory: false
    # CPUs the process may run on, e.g. [1]; [] = any.
    cpu_affinity: []
    # Python's GIL switch interval of the process, s (sys.setswitchinterval; Python's default
    # 0.005): a thread waiting for the GIL gets it after about this long, so the callback thread
    # does not wait behind another thread's Python work. At start-up the longest gap between
    # the controller's torque commands was 22-25 ms with 0.0005 against 62-80 ms with 0.005
    # (bench/bench_faults.py --only gaps, two pairs, load 2.3-2.7).
    gil_switch_interval_s: 0.0005
    # A main thread that has not come back from the executor (a callback or a wait) for this
    # long writes every thread's Python stack to stderr (faulthandler), once per stall: a stuck
    # node says where it is stuck. 0 = off.
    stall_dump_s: 5.0
