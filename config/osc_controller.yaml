# osc_controller parameters:
#   osc_controller --ros-args --params-file config/osc_controller.yaml [-p lockstep:=true -p use_sim_time:=true]
# Keys = fields of excavator_control.nodes.osc_controller.OscControllerParams (tests check that
# they match). Task axes are (x, y, theta) of the bucket tip; docs/controller.md has the details.
# Complete file: every parameter must be set here (a missing, unknown, duplicate or malformed
# key stops the node naming this file and the key); -p name:=value overrides on top.
/**:
  ros__parameters:
    # --- loop -------------------------------------------------------------------------------
    # Control rate, Hz. realtime: a steady-clock timer; lockstep: steps per second of sim time
    # (the sensors run at 500 Hz, so at 200 Hz every 2nd or 3rd joint state is stepped on and
    # every one is answered). The loop holds 500 Hz on this machine (bench/bench_graph.py).
    rate_hz: 200.0
    # realtime cycle: sensor = a cycle on the first joint state at or after each due time
    # (synchronised to the sensor stream, read-update-write: no timer wait between a reading
    # and its command); timer = a steady-clock timer at rate_hz on the newest joint state.
    # Lockstep is always sensor-synchronised.
    cycle: sensor
    # Lockstep with valve_sim (time_mode: lockstep) and hardware_interface (lockstep: true);
    # run with use_sim_time: true. The hardware interface waits for this node's answer:
    # deterministic runs.
    lockstep: false
    # Lockstep only. due: answer the joint states a cycle runs on (and any state sent again),
    # header.stamp = the next cycle's due time; the hardware interface answers the readings
    # before it with the same command, without waiting (fewer messages per step). every:
    # answer every joint state (header.stamp = its stamp). The same results either way.
    lockstep_answer: due

    # --- live task-space PD (eqs. 3-4: kp = (2 pi f_n)^2, kd = 2 zeta 2 pi f_n per axis) -------
    # Per axis x, y, theta. Hz. 3 Hz is the paper's real controller; the whole-arm resonance
    # near 3 Hz caps it (feedback alone goes unstable between 8 and 12 Hz on this plant).
    # These two may be changed while running (ros2 param set); the rest needs a restart.
    natural_frequency_hz: [3.0, 3.0, 3.0]
    # Per axis x, y, theta; dimensionless.
    damping_ratio: [0.7, 0.7, 0.7]
    # Mode "none" is the paper's pure PD (no model terms); true adds gravity g(q) to it.
    # Idle hold always has gravity compensation.
    gravity_compensation: false

    # --- model, trajectories, tables ------------------------------------------------------------
    # The controller's simple model (online compensation, table matching). Relative to the
    # package's config directory.
    model_file: model.yaml
    # Named trajectories (<name>.yaml). "" = the package's config/trajectories; relative paths
    # are taken from the working directory.
    trajectory_dir: ""
    # Feedforward table library (*.fftable.npz, written by compensation_cacher). Relative to the
    # working directory; absolute allowed. The launch file's table_dir argument (default
    # "tables") overrides this value: launch with table_dir:=... to change it there.
    table_dir: tables

    # --- which cache to look up (mode "cached") ------------------------------------------------
    # The simulated controller the cacher ran. Together with the model they give the
    # controller hash a table must carry: change them to select another cache (e.g. the 12 Hz
    # stiff-model cache of Fig. 11: cache_natural_frequency_hz: 12.0, cache_compliant: false).
    # Simulated PD natural frequency (all axes), Hz.
    cache_natural_frequency_hz: 3.0
    # Simulated PD damping ratio (all axes).
    cache_damping_ratio: 0.7
    # Simulated control rate = table rate, Hz (must be >= rate_hz).
    cache_rate_hz: 500.0
    # Simulated time after the trajectory's end, s.
    cache_settle_s: 1.0
    # Model integration step, s.
    cache_step_s: 5.0e-4
    # Model simulated with its compliance springs (false = the stiff model).
    cache_compliant: true

    # --- goals ------------------------------------------------------------------------------------
    # After the trajectory's end, keep tracking its final pose this long before the goal
    # succeeds (the result's final_error is taken then), s.
    settle_s: 1.0
    # IK branch for feasibility checks: down (normal excavator configuration) or up.
    elbow: down
    # Trajectories are checked against machine.yaml joint_velocity_limit_rad_s x this, (0, 1].
    joint_speed_margin: 1.0
    # A goal's first pose must be within this of the measured tip (no implicit approach move):
    # m and deg.
    start_tolerance_m: 0.05
    start_tolerance_deg: 5.0

    # --- safety and monitoring -------------------------------------------------------------------
    # realtime: no new /joint_states for this long (wall clock) -> stop commanding (the
    # hardware_interface watchdog then goes neutral and latches) and abort the goal. s.
    # hardware_interface already goes neutral after its own sensor_timeout_s (50 ms); this is
    # the goal's integrity (the reference must not run on while the arm stands still). 0.25 s
    # rides through the ~0.1 s scheduling stalls of a loaded 2-core machine.
    joint_state_timeout_s: 0.25
    # /osc/status rate (wall clock), Hz.
    status_rate_hz: 10.0
    # Action feedback rate (wall clock), Hz.
    feedback_rate_hz: 10.0
    # /diagnostics rate (wall clock), Hz.
    diagnostics_rate_hz: 2.0
    # Window of the period-deviation / compute-time statistics (p50/p99/max), s of cycles.
    stats_window_s: 5.0
    # Joint states beyond the joint limits (machine.yaml) by more than this are implausible
    # and refused (never commanded on), deg.
    state_range_margin_deg: 5.0
    # realtime: joint states stamped further than this from the node's clock (past or future)
    # are refused, s.
    stamp_tolerance_s: 0.1
    # lockstep: a joint state stamped more than this after the previous one is refused, s.
    max_state_jump_s: 1.0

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
