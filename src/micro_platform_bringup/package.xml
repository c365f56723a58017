<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>micro_platform_bringup</name>
  <version>0.1.0</version>
  <description>Bring-up of the micro positioning platform: the graph launcher used without ros2, launch files for the simulator and the hardware, parameter files, and the hardware run.</description>
  <maintainer email="maintainers@micro-platform.example.org">micro platform control maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>micro_platform_interfaces</exec_depend>
  <exec_depend>micro_platform_control</exec_depend>
  <exec_depend>micro_platform_sim</exec_depend>
  <exec_depend>micro_platform_hw</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
