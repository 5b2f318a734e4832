<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant defaults of an excavator-osc graph (scripts/env.sh exports
  FASTDDS_DEFAULT_PROFILES_FILE=<this file> unless a profiles file is already set;
  docs/deployment.md, "Discovery and domain").

  Only discovery timing changes; the wire protocol, transports, QoS and the
  ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS handling stay rmw_fastrtps's, so a driver
  without this file (its own process, C++, another vendor's DDS) talks to these nodes as before.

  Why: a participant announces itself (SPDP DATA(p)) 5 times at 100 ms when it starts, then
  every 3 s. Nodes started together (a launch, a test's graph) on a busy 2-core machine come up
  over a second or two, and a pair whose first announcements crossed before both listened found
  each other only at the next periodic announcement: in bench/bench_discovery.py (a listener,
  then three publishers started at once; 2026-12-18, 10 trials) a publisher's first message
  reached the listener p50 2.83 s after both were ready, over 1 s in 22 of 30 cases. Announcing
  30 times at 100 ms (the first 3 s) closes that window: p50 0.09 s, max 0.21 s, in the same
  run. The cost: 30 small announcement datagrams instead of 5 per participant start and peer
  port (this host only with localhost discovery).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="excavator_osc_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>30</count>
              <period>
                <sec>0</sec>
                <nanosec>100000000</nanosec>
              </period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
