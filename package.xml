<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>excavator_osc</name>
  <version>0.1.0</version>
  <description>Operational space control of a hydraulic excavator arm with cached open-loop compensation: controller, hardware interface, valve/encoder simulator, compensation cacher, recorder, replay and analysis tools.</description>
  <maintainer email="maintainers@excavator-osc.org">excavator-osc maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>std_srvs</depend>
  <depend>builtin_interfaces</depend>
  <depend>excavator_msgs</depend>
  <exec_depend>ament_index_python</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Also needed, from PyPI (no rosdep key everywhere): pin (pinocchio), rosbags, mcap,
       mcap-ros2-support. See requirements.txt. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
