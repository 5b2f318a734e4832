# recorder parameters:  recorder --ros-args --params-file config/recorder.yaml [-p session:=name]
# Keys = fields of excavator_control.nodes.recorder.RecorderParams (tests check they match).
# Complete file: every parameter must be set here (a missing, unknown, duplicate or malformed
# key stops the node naming this file and the key); -p name:=value overrides on top.
/**:
  ros__parameters:
    # Topics to record: "TOPIC [TYPE [reliable|best_effort]]". A topic with a type is
    # subscribed at start-up (recording starts with the session, before the publishers exist)
    # with that reliability, which must be what its publishers offer; a bare TOPIC is
    # subscribed when discovery finds its publishers. An empty list ([]) records every topic
    # found (except exclude_topics). The action's feedback and status are hidden topics.
    topics:
      - /valve/command excavator_msgs/msg/ValveCommand reliable
      - /valve/sensors excavator_msgs/msg/SensorReading best_effort
      - /joint_states sensor_msgs/msg/JointState best_effort
      - /joint_torque_command excavator_msgs/msg/JointTorqueCommand reliable
      - /osc/tracking excavator_msgs/msg/TaskSpaceTracking reliable
      - /osc/status excavator_msgs/msg/ControllerStatus reliable
      - /sim/true_state excavator_msgs/msg/TrueState best_effort
      - /diagnostics diagnostic_msgs/msg/DiagnosticArray reliable
      - /clock rosgraph_msgs/msg/Clock best_effort
      - /osc/follow_trajectory/_action/feedback excavator_msgs/action/FollowTrajectory_FeedbackMessage reliable
      - /osc/follow_trajectory/_action/status action_msgs/msg/GoalStatusArray reliable
    exclude_topics: [/parameter_events]
    # Bag directory name; "" = local time YYYYmmdd-HHMMSS. The bag is <bag_dir>/<session>/.
    session: ""
    bag_dir: bags
    # Graph discovery period (topics without a type are subscribed within this), wall s.
    discovery_period_s: 1.0
    # Status log line (messages per topic, CPU) and metadata.yaml update period, s.
    status_period_s: 10.0
    # An MCAP chunk is written (and handed to the OS) when it reaches chunk_size_kb or its
    # first message is chunk_max_age_s old: at most ~chunk_max_age_s of data is lost on SIGKILL.
    # The graph's full rate is ~300 kB/s, so 256 KiB is ~1 s of data.
    chunk_size_kb: 256
    chunk_max_age_s: 1.0
    # Split into <session>_0.mcap, _1.mcap, ... past this size (MB) or duration (s); 0 = off.
    max_bag_size_mb: 0.0
    max_bag_duration_s: 0.0
    # Subscription queue depth (absorbs bursts while the recorder is busy writing).
    queue_depth: 100
    # Executor: events (rclpy's EventsExecutor: less CPU per message) or single
    # (SingleThreadedExecutor). bench/bench_recorder.py measures both.
    executor: events
