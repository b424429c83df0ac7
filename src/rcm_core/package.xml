<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rcm_core</name>
  <version>0.1.0</version>
  <description>ROS-free core of the RCM navigation stack: R2R formats and data layer, graph, panoramic environment, conventions, metrics, vocabulary, the navigator and matching-critic models, rollouts, beam search, checkpoints</description>
  <maintainer email="rcm-nav@example.org">RCM navigation stack developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-h5py</exec_depend>
  <exec_depend>python3-pytorch</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
