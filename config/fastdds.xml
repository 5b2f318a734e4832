<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant defaults of an excavator-osc graph (scripts/env.sh exports
  FASTDDS_DEFAULT_PROFILES_FILE=<this file> unless a profiles file is already set;
  docs/deployment.md "Discovery").

  Only discovery timing changes; the wire protocol, transports, QoS and the
  ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS handling stay rmw_fastrtps's, so a driver
  without this file (its own process, C++, another vendor's DDS) talks to these nodes as before.

  Why: a participant announces itself (SPDP DATA(p)) 5 times at 100 ms when it starts, then
  every 3 s. Nodes started together (a launch, a test's graph) on a busy 2-core machine come up
  over a second or two, and a pair whose first announcements crossed before both listened found
  each other only at the next periodic announcement: 2.6-3.0 s after both were ready in 12 of 24
  cases of bench/bench_discovery.py (four participants started at once). Announcing 30 times
  at 100 ms (the first 3 s) closes that window: 0.00-0.19 s in 24 of 24. The cost is ~300
  small UDP/SHM datagrams per participant per start-up, on this host only.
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
