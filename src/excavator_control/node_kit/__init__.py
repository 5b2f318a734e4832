"""The small shared part a node, or a real valve driver, is built on: the runner, named QoS,
parameters from frozen dataclasses, real-time options. ROS 2 (rclpy) only; no controller code.

Read in this order (about 1000 lines, docs/driver_contract.md says what a driver must do):

- :mod:`~excavator_control.node_kit.common`: ``run_node`` (the ``main()`` of every node: signal
  handling, executor, the safe output on the way out, one-line reports of user errors; a node
  whose constructor fails ends at once, ``exit_at_start_up``), time conversions,
  ``/diagnostics`` helpers.
- :mod:`~excavator_control.node_kit.qos`: the named QoS profiles of the graph (SENSOR, COMMAND,
  LATCHED, STATUS) and their rosbag2 metadata form.
- :mod:`~excavator_control.node_kit.params`: one ROS parameter per field of a frozen dataclass,
  with the same strict conversion as the YAML loaders (unknown, missing, mistyped keys refused).
- :mod:`~excavator_control.node_kit.realtime`: ``executor``, ``thread_priority``,
  ``lock_memory``, ``cpu_affinity``, ``stall_dump_s`` (:class:`RealtimeParams`, declared by
  time-critical nodes).
- :mod:`~excavator_control.node_kit.publish`: ``guarded(node, publisher)``, a publisher whose
  writes refused by the middleware are counted and logged instead of raised.
- :mod:`~excavator_control.node_kit.matching`: :class:`MatchWatch`, which names (ERROR log,
  ``unmatched_endpoints`` on ``/diagnostics``) publishers and subscriptions that the ROS graph
  lists with compatible QoS but DDS has not matched, and lists the nodes a writer delivers to
  (the controller's ``osc_controller: readers``, which ``excavator_goal --wait-recorder``
  reads).
- :mod:`~excavator_control.node_kit.wire`: :class:`Encoder` / :class:`Decoder`, the hot
  messages as CDR bytes (raw subscriptions, prepared bytes published as they are) without
  rclpy's per-message conversion; checked against rclpy's serializer, ``EXCAVATOR_WIRE=typed``
  for the typed path.

``excavator_sim/nodes/valve_sim.py`` is the worked example. The modules were
``excavator_control.nodes.{common,params,qos,realtime}``; those names still import.
"""
