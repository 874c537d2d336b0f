<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hvts_ros</name>
  <version>0.1.0</version>
  <description>ROS 2 emulation of an ECU-driven camless electro-hydraulic valve train: crank, ECU and one plant node per valve integrating the hydraulic valve timing system model in real time.</description>
  <maintainer email="hvts-ros-maintainers@users.noreply.github.com">hvts_ros maintainers</maintainer>
  <license file="LICENSE">Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- joint_state_node publishes sensor_msgs/JointState on joint_states -->
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>hvts_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- the RK4 kernel is compiled with numba -->
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- recorder_node writes rosbag2 MCAP bags with rosbags (PyPI: rosbags); hvts analyze reads
       them with it and recovers cut bags with mcap (PyPI: mcap) -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <!-- the live view of hvts view and hvts bench: a Foxglove WebSocket server (PyPI: foxglove-sdk) -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- the model's reference solution (hvts_ros.model.reference) and the second bag reader -->
  <test_depend>python3-scipy</test_depend>
  <test_depend>python3-mcap-ros2-support-pip</test_depend>
  <!-- the WebSocket client of the live view test -->
  <test_depend>python3-websockets</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
