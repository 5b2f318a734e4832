# replay parameters:  replay --ros-args --params-file config/replay.yaml -p bag:=bags/<session>
# Keys = fields of excavator_control.nodes.replay.ReplayParams (tests check they match).
# Complete file: every parameter must be set here (a missing, unknown, duplicate or malformed
# key stops the node naming this file and the key); -p name:=value overrides on top.
/**:
  ros__parameters:
    # Bag directory (bags/<session>) or one .mcap file. Required.
    bag: ""
    # Playback speed factor (> 0): 2.0 = twice as fast.
    rate: 1.0
    # Start again from the beginning when done (forever); otherwise exit when done.
    loop: false
    # Replay only these topics ([] = all topics of the bag).
    topics: []
    # Topic renames, "/from:=/to".
    remap: []
    # Skip the first seconds of the bag, s.
    start_offset_s: 0.0
    # Publish /clock from bag time so nodes with use_sim_time follow the bag.
    publish_clock: false
    # /clock at most this often (bag time), Hz.
    clock_rate_hz: 200.0
    # Before starting, wait up to this long for a subscriber on every topic, s (0 = no wait).
    wait_for_subscribers_s: 0.0
    # Then wait this long, s.
    start_delay_s: 0.2
    # Busy-wait this long before each due time instead of sleeping (precision vs CPU), s.
    spin_wait_s: 0.0005
    # Messages read ahead by the reader thread.
    prefetch_messages: 5000
    # SCHED_FIFO priority of the playback thread (1-99, needs root/CAP_SYS_NICE; 0 = off).
    # On a loaded machine this keeps the scheduling error at ~0.05 ms instead of several ms.
    realtime_priority: 0
