# recorder parameters:  recorder --ros-args --params-file config/recorder.yaml [-p session:=name]
# Keys = fields of excavator_control.nodes.recorder.RecorderParams (tests check they match).
# Complete file: every parameter must be set here (a missing, unknown, duplicate or malformed
# key stops the node naming this file and the key); -p name:=value overrides on top.
/**:
  ros__parameters:
    # Topics to record. An empty list ([]) records every topic found (except exclude_topics).
    topics:
      - /valve/command
      - /valve/sensors
      - /joint_states
      - /joint_torque_command
      - /osc/tracking
      - /osc/status
      - /sim/true_state
      - /diagnostics
      - /clock
      - /osc/follow_trajectory/_action/feedback
      - /osc/follow_trajectory/_action/status
    exclude_topics: [/parameter_events]
    # Bag directory name; "" = local time YYYYmmdd-HHMMSS. The bag is <bag_dir>/<session>/.
    session: ""
    bag_dir: bags
    # Graph discovery period (new publishers are subscribed within this), s.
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
