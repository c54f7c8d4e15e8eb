<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>procan_ros</name>
  <version>0.1.0</version>
  <description>
    ROS 2 node graph that simulates and controls PROCaN, a free-floating space robot (6-DOF arm
    on a CubeSat-sized base) that finds, reaches and captures a dead 1U CubeSat: PyBullet
    zero-gravity world, servo driver, CubeSat detector, laser range fusion, Generalized-Jacobian
    capture controller, MCAP recorder and player.
  </description>
  <maintainer email="procan-dev@example.com">procan_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rmw_fastrtps_cpp</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pybullet, torch, mcap, mcap-ros2-support and rosbags come from requirements.txt (pip). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
