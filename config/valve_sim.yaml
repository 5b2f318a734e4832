# valve_sim parameters:  valve_sim --ros-args --params-file config/valve_sim.yaml [-p time_mode:=lockstep]
# Keys = fields of excavator_sim.nodes.valve_sim.ValveSimParams (tests check they match).
# valve_sim stands in for a real valve driver: it honours docs/driver_contract.md.
# Complete file: every parameter must be set here (a missing, unknown, duplicate or malformed
# key stops the node naming this file and the key); -p name:=value overrides on top.
/**:
  ros__parameters:
    # The simulated machine (plant model, sensors). Relative to this config directory.
    plant_file: plant.yaml
    # realtime: integrate against the system clock (like the machine).
    # lockstep: the sim owns /clock and steps only when the loop has answered each reading
    #   (run the other nodes with use_sim_time:=true, hardware_interface with lockstep:=true).
    time_mode: realtime
    # /valve/sensors rate = integration step rate, Hz. 500 Hz: 2.5x the 200 Hz controller,
    # 11x the 45 Hz valve bandwidth.
    sensor_rate_hz: 500.0
    # /sim/true_state (ground truth, debugging only), Hz; every n-th sensor step.
    true_state_rate_hz: 100.0
    # THE DRIVER'S OWN SAFETY (contract): no valid /valve/command for this long (receive
    # time) -> spool command neutral. s. 25 sensor periods; the hardware_interface normally
    # commands at every reading (2 ms).
    command_timeout_s: 0.05
    # realtime only: a command older than command_decay_after_s (s; 3 sensor periods) decays
    # toward neutral with time constant command_decay_tau_s (s; 0 = no decay: the last command
    # is held in full until command_timeout_s). Neutral by command_timeout_s either way. Why
    # (docs/faults.md): holding the last command in full for 50 ms after the HI died mid-goal
    # moved the tip up to 37 mm; decayed, up to 12.7 mm (10 episodes each), and the hold under
    # load was unchanged (0.2 vs 0.3 mm over 15 s; ~10 decays/s, 0.3/s below 10 %).
    command_decay_after_s: 0.006
    command_decay_tau_s: 0.005
    # lockstep only (wall clock, s): wait this long for the answer to a reading, then step
    # with the spool neutral and count a lockstep timeout. Before the first answer ever the
    # sim waits indefinitely.
    lockstep_timeout_s: 1.0
    # lockstep only (wall clock, s): re-send the unanswered reading (same stamp and sequence)
    # this often, in case the first copy was missed (best-effort sensor QoS).
    lockstep_resend_s: 0.1
    # lockstep only: sim time of the first reading, s (0 reads as "no time yet" in ROS).
    lockstep_start_time_s: 1.0
    # realtime only: at most this many integration steps per tick (20 ms of lag at 500 Hz,
    # well below the hardware_interface's 50 ms sensor timeout); a longer stall is dropped
    # (the sim falls behind the wall clock) and counted as skipped steps. When the machine is
    # too loaded for the sim to keep real time, this keeps readings frequent; use lockstep.
    max_catchup_steps: 10
    # realtime only: tick from a dedicated thread sleeping to absolute deadlines (true), or
    # from an rclpy timer (false; costs one executor wake-up per tick: ~10 % more CPU).
    realtime_thread: true
    # /diagnostics rate (wall clock), Hz.
    diagnostics_rate_hz: 2.0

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
