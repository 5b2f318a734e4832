# The excavator-osc node graph, in ROS 2's YAML launch format.
#
#   ros2 launch excavator_osc excavator.launch.yaml [name:=value ...]   (full ROS 2 install)
#   excavator_launch [name:=value ...]                                    (pip/venv setup)
#   e.g. excavator_launch lockstep:=true record:=false
#        excavator_launch driver:=external     (a real valve driver, started separately)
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
      name: lockstep
      default: 'false'
      choice:
        - value: 'false'
        - value: 'true'
      description: >-
        false - real time: valve_sim integrates against the wall clock (like the machine);
        true - lockstep: valve_sim owns /clock and advances one step only when the loop has
        answered; every other node runs on sim time and answers every step (deterministic).
  - arg:
      name: driver
      default: sim
      choice:
        - value: sim
        - value: external
      description: >-
        sim - start valve_sim (the simulated machine); external - start everything but
        valve_sim: a valve driver started separately (docs/driver_contract.md) publishes
        /valve/sensors, and driver_wait reports until its readings arrive. With lockstep:=true
        the external driver must be a lockstep simulator (it owns /clock). An external driver
        gets the valve-robust inner loop (config/hardware_interface_realtime.yaml) in both modes.
  - arg:
      name: one_process
      default: 'false'
      choice:
        - value: 'false'
        - value: 'true'
      description: >-
        With driver:=sim - true: valve_sim and hardware_interface in one process and one
        executor (driver_side; the same topics), the deployment beside the valve driver;
        false: separate processes.
  - arg:
      name: thread_priority
      default: '0'
      description: >-
        SCHED_FIFO priority (1-99) of valve_sim, hardware_interface and osc_controller in real
        time (never applied in lockstep); 0 - normal scheduling. Run an external valve driver
        at the same priority. Refused (no privilege) - one warning, normal scheduling
        (docs/deployment.md).
  - arg:
      name: lock_memory
      default: 'false'
      description: mlockall in valve_sim, hardware_interface and osc_controller.
  - arg:
      name: config_dir
      default: $(find-pkg-share excavator_osc)/config
      description: Directory holding the nodes' parameter files (valve_sim.yaml, plant.yaml, ...).
  - arg:
      name: plant_file
      default: plant.yaml
      description: The simulated machine (relative to config_dir, or absolute).
  - arg:
      name: table_dir
      default: tables
      description: Feedforward table library of osc_controller (relative to the working directory, or absolute).
  - arg:
      name: record
      default: 'true'
      description: Start the recorder (an MCAP bag under bags/<session>/).
  - arg:
      name: session
      default: ''
      description: Recording session name (empty - the recorder picks a timestamped one).

  # valve_sim only with driver:=sim ($(equals ...): launch >= Iron). One entry per time mode
  # (the launch format has no expressions to turn the lockstep flag into the time_mode string).
  # The sim always runs on its own clock.
  - group:
      if: $(equals $(var driver) sim)
      children:
        - group:
            unless: $(var one_process)
            children:
              - node:
                  unless: $(var lockstep)
                  pkg: excavator_osc
                  exec: valve_sim
                  name: valve_sim
                  output: screen
                  on_exit: shutdown
                  param:
                    - from: $(var config_dir)/valve_sim.yaml
                    - name: plant_file
                      value: $(var plant_file)
                      type: str
                    - name: time_mode
                      value: realtime
                      type: str
                    - name: thread_priority
                      value: $(var thread_priority)
                      type: int
                    - name: lock_memory
                      value: $(var lock_memory)
                      type: bool
              - node:
                  if: $(var lockstep)
                  pkg: excavator_osc
                  exec: valve_sim
                  name: valve_sim
                  output: screen
                  on_exit: shutdown
                  param:
                    - from: $(var config_dir)/valve_sim.yaml
                    - name: plant_file
                      value: $(var plant_file)
                      type: str
                    - name: time_mode
                      value: lockstep
                      type: str
                    - name: thread_priority
                      value: $(var thread_priority)
                      type: int
                    - name: lock_memory
                      value: $(var lock_memory)
                      type: bool

        # one_process:=true: valve_sim + hardware_interface in one process (driver_side; no
        # name: a launch 'name' would rename both of its nodes)
        - group:
            if: $(var one_process)
            children:
              - node:
                  unless: $(var lockstep)
                  pkg: excavator_osc
                  exec: driver_side
                  output: screen
                  on_exit: shutdown
                  param:
                    - from: $(var config_dir)/valve_sim.yaml
                    - from: $(var config_dir)/hardware_interface.yaml
                    - from: $(var config_dir)/hardware_interface_realtime.yaml
                    - name: use_sim_time
                      value: $(var lockstep)
                      type: bool
                    - name: plant_file
                      value: $(var plant_file)
                      type: str
                    - name: time_mode
                      value: realtime
                      type: str
                    - name: lockstep
                      value: false
                    - name: thread_priority
                      value: $(var thread_priority)
                      type: int
                    - name: lock_memory
                      value: $(var lock_memory)
                      type: bool
              - node:
                  if: $(var lockstep)
                  pkg: excavator_osc
                  exec: driver_side
                  output: screen
                  on_exit: shutdown
                  param:
                    - from: $(var config_dir)/valve_sim.yaml
                    - from: $(var config_dir)/hardware_interface.yaml
                    - name: use_sim_time
                      value: $(var lockstep)
                      type: bool
                    - name: plant_file
                      value: $(var plant_file)
                      type: str
                    - name: time_mode
                      value: lockstep
                      type: str
                    - name: lockstep
                      value: true
                    - name: thread_priority
                      value: $(var thread_priority)
                      type: int
                    - name: lock_memory
                      value: $(var lock_memory)
                      type: bool


  # driver:=external: nothing here publishes /valve/sensors. driver_wait says so until the
  # driver's readings arrive, then reports the driver's rate, and a loss of its readings.
  - node:
      if: $(equals $(var driver) external)
      pkg: excavator_osc
      exec: excavator_driver_wait
      name: driver_wait
      output: screen
      on_exit: shutdown
      args: --follow

  # hardware_interface in its own process, unless driver_side (one_process:=true) holds it
  - group:
      if: $(not-equals $(var driver)$(var one_process) simtrue)
      children:
        - node:
            unless: $(var lockstep)
            pkg: excavator_osc
            exec: hardware_interface
            name: hardware_interface
            output: screen
            on_exit: shutdown
            param:
              - from: $(var config_dir)/hardware_interface.yaml
              # real time: the valve-robust inner loop (see that file)
              - from: $(var config_dir)/hardware_interface_realtime.yaml
              - name: lockstep
                value: $(var lockstep)
                type: bool
              - name: use_sim_time
                value: $(var lockstep)
                type: bool
              - name: thread_priority
                value: $(var thread_priority)
                type: int
              - name: lock_memory
                value: $(var lock_memory)
                type: bool
        # lockstep with valve_sim: the stiff inner loop tuned to valve_sim's valve (the paper's
        # experiments need it); with an external driver: the valve-robust loop of the real-time
        # file (its header), the driver's valve being unknown
        - node:
            if: $(equals $(var driver)$(var lockstep) simtrue)
            pkg: excavator_osc
            exec: hardware_interface
            name: hardware_interface
            output: screen
            on_exit: shutdown
            param:
              - from: $(var config_dir)/hardware_interface.yaml
              - name: lockstep
                value: $(var lockstep)
                type: bool
              - name: use_sim_time
                value: $(var lockstep)
                type: bool
              - name: thread_priority
                value: $(var thread_priority)
                type: int
              - name: lock_memory
                value: $(var lock_memory)
                type: bool
        - node:
            if: $(equals $(var driver)$(var lockstep) externaltrue)
            pkg: excavator_osc
            exec: hardware_interface
            name: hardware_interface
            output: screen
            on_exit: shutdown
            param:
              - from: $(var config_dir)/hardware_interface.yaml
              - from: $(var config_dir)/hardware_interface_realtime.yaml
              - name: lockstep
                value: $(var lockstep)
                type: bool
              - name: use_sim_time
                value: $(var lockstep)
                type: bool
              - name: thread_priority
                value: $(var thread_priority)
                type: int
              - name: lock_memory
                value: $(var lock_memory)
                type: bool

  - node:
      pkg: excavator_osc
      exec: osc_controller
      name: osc_controller
      output: screen
      on_exit: shutdown
      param:
        - from: $(var config_dir)/osc_controller.yaml
        - name: table_dir
          value: $(var table_dir)
          type: str
        - name: lockstep
          value: $(var lockstep)
          type: bool
        - name: use_sim_time
          value: $(var lockstep)
          type: bool
        - name: thread_priority
          value: $(var thread_priority)
          type: int
        - name: lock_memory
          value: $(var lock_memory)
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
          value: $(var lockstep)
          type: bool
