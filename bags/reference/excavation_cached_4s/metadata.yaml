rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 3996000000
  starting_time:
    nanoseconds_since_epoch: 1000000000
  message_count: 2264
  topics_with_message_count:
  - topic_metadata:
      name: /valve/command
      type: excavator_msgs/msg/ValveCommand
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: reliable
        durability: volatile
        deadline: &id004
          sec: 9223372036
          nsec: 854775807
        lifespan: &id005
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration: &id006
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_f54edb534631af43defda40f213b6f14be1aafe780942caeed0a1b13bcc86c26
    message_count: 80
  - topic_metadata:
      name: /valve/sensors
      type: excavator_msgs/msg/SensorReading
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: best_effort
        durability: volatile
        deadline: &id001
          sec: 9223372036
          nsec: 854775807
        lifespan: &id002
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration: &id003
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_8a21ded2928dd725af978f4d4d26059c24436496c90b3b34177ae7a0e831f3ed
    message_count: 80
  - topic_metadata:
      name: /joint_states
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: best_effort
        durability: volatile
        deadline: *id001
        lifespan: *id002
        liveliness: automatic
        liveliness_lease_duration: *id003
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 1000
  - topic_metadata:
      name: /joint_torque_command
      type: excavator_msgs/msg/JointTorqueCommand
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: reliable
        durability: volatile
        deadline: *id004
        lifespan: *id005
        liveliness: automatic
        liveliness_lease_duration: *id006
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_cac492930da0b490ae0327a95bad057c47d713e52a0ca67a88f60db4f7965f3b
    message_count: 80
  - topic_metadata:
      name: /osc/tracking
      type: excavator_msgs/msg/TaskSpaceTracking
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline: &id007
          sec: 9223372036
          nsec: 854775807
        lifespan: &id008
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration: &id009
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_08a74d0842781c53abe1f154a32c15a1e230816a186b43881c45efa41748ebd2
    message_count: 800
  - topic_metadata:
      name: /osc/status
      type: excavator_msgs/msg/ControllerStatus
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline: *id007
        lifespan: *id008
        liveliness: automatic
        liveliness_lease_duration: *id009
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_98bed3151f814a3f717d4f5e7c36631b1e6ce7a92cf742420e59693a001b7017
    message_count: 40
  - topic_metadata:
      name: /sim/true_state
      type: excavator_msgs/msg/TrueState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: best_effort
        durability: volatile
        deadline: *id001
        lifespan: *id002
        liveliness: automatic
        liveliness_lease_duration: *id003
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_9959fd17d9d2fdfb17a7e44b6f8ddedd70831696be0675cef1d624cc3de5c7d0
    message_count: 100
  - topic_metadata:
      name: /diagnostics
      type: diagnostic_msgs/msg/DiagnosticArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline: *id007
        lifespan: *id008
        liveliness: automatic
        liveliness_lease_duration: *id009
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
    message_count: 8
  - topic_metadata:
      name: /clock
      type: rosgraph_msgs/msg/Clock
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: best_effort
        durability: volatile
        deadline: *id001
        lifespan: *id002
        liveliness: automatic
        liveliness_lease_duration: *id003
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
    message_count: 40
  - topic_metadata:
      name: /osc/follow_trajectory/_action/feedback
      type: excavator_msgs/action/FollowTrajectory_FeedbackMessage
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline: *id007
        lifespan: *id008
        liveliness: automatic
        liveliness_lease_duration: *id009
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_3cc178ae3318bbb51b038d6c97c7dcdc3612c9876a05014d51042b868d7f80ef
    message_count: 35
  - topic_metadata:
      name: /osc/follow_trajectory/_action/status
      type: action_msgs/msg/GoalStatusArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e
    message_count: 1
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - excavation_cached_4s_0.mcap
  files:
  - path: excavation_cached_4s_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1000000000
    duration:
      nanoseconds: 3996000000
    message_count: 2264
  custom_data:
    excavator_osc.source: offline closed loop (excavator_make_reference_bag), lockstep
      order
    excavator_osc.trajectory: excavation
    excavator_osc.mode: cached
    excavator_osc.hold_s: '0.5'
    excavator_osc.duration_s: '4'
    excavator_osc.friction_scale: '1'
    excavator_osc.decimate: /clock=50,/joint_states=2,/joint_torque_command=10,/sim/true_state=4,/valve/command=25,/valve/sensors=25
  ros_distro: kilted
