# The excavator-osc node graph, in ROS 2's YAML launch format.
#
#   ros2 launch excavator_osc excavator.launch.yaml [name:=value ...]   (full ROS 2 install)
#   excavator_launch [name:=value ...]                                    (pip/venv setup)
#
# excavator_launch implements a strict subset of the format (docs/launch.md); keep this file
# inside it. Attribute values are strings ('false', not false): launch_yaml does not convert
# YAML types. Parameter files are applied in order, then the values below, so the arguments
# override the YAML config. `type:` stops an argument such as session:=123 from turning into
# an integer parameter (a substituted value is otherwise read as YAML).
#
# on_exit: shutdown (honoured by ros2 launch on Jazzy and later; Humble ignores it) makes
# ros2 launch stop the whole graph when any node exits, as excavator_launch always does.
# Either way every node must leave the machine safe on its own when a peer disappears
# (hardware_interface watchdog -> neutral spool).
launch:
  - arg:
      name: use_sim_time
      default: 'false'
      description: Use /clock (published by valve_sim in lockstep mode) instead of the wall clock.
  - arg:
      name: time_mode
      default: realtime
      description: >-
        realtime - valve_sim integrates against the wall clock (like the machine);
        lockstep - valve_sim owns /clock and advances one step only when the loop has
        answered (use with use_sim_time:=true).
      choice:
        - value: realtime
        - value: lockstep
  - arg:
      name: config_dir
      default: $(find-pkg-share excavator_osc)/config
      description: Directory holding the nodes' parameter files (valve_sim.yaml, plant.yaml, ...).
  - arg:
      name: record
      default: 'true'
      description: Start the recorder (an MCAP bag under bags/<session>/).
  - arg:
      name: session
      default: ''
      description: Recording session name (empty - the recorder picks a timestamped one).

  - node:
      pkg: excavator_osc
      exec: valve_sim
      name: valve_sim
      output: screen
      on_exit: shutdown
      param:
        - from: $(var config_dir)/valve_sim.yaml
        - from: $(var config_dir)/plant.yaml
        - name: time_mode
          value: $(var time_mode)
          type: str
        - name: use_sim_time
          value: $(var use_sim_time)
          type: bool

  - node:
      pkg: excavator_osc
      exec: hardware_interface
      name: hardware_interface
      output: screen
      on_exit: shutdown
      param:
        - from: $(var config_dir)/hardware_interface.yaml
        - name: use_sim_time
          value: $(var use_sim_time)
          type: bool

  - node:
      pkg: excavator_osc
      exec: osc_controller
      name: osc_controller
      output: screen
      on_exit: shutdown
      param:
        - from: $(var config_dir)/osc_controller.yaml
        - name: use_sim_time
          value: $(var use_sim_time)
          type: bool

  - node:
      if: $(var record)
      pkg: excavator_osc
      exec: recorder
      name: recorder
      output: screen
      on_exit: shutdown
      param:
        - from: $(var config_dir)/recorder.yaml
        - name: session
          value: $(var session)
          type: str
        - name: use_sim_time
          value: $(var use_sim_time)
          type: bool
