<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rcm_bringup</name>
  <version>0.1.0</version>
  <description>Bringup of the RCM navigation stack: the demo, the launcher, recorder, replay, rcm_say and the nodes' default parameters</description>
  <maintainer email="rcm-nav@example.org">RCM navigation stack developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rcm_core</exec_depend>
  <exec_depend>rcm_world</exec_depend>
  <exec_depend>rcm_interfaces_py</exec_depend>
  <exec_depend>rcm_sim_node</exec_depend>
  <exec_depend>rcm_navigator_node</exec_depend>
  <exec_depend>rcm_critic_node</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
