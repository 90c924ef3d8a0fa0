<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>kilobot_swarm</name>
  <version>0.1.0</version>
  <description>Minimalist exploration strategies for Kilobot swarms: LMCRW and Boolean-network
    controllers, a fast batch simulator, first-passage survival analysis and ROS 2 nodes.</description>
  <maintainer email="maintainers@example.org">kilobot_swarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>  <!-- the simulator and the worker are lifecycle nodes -->
  <exec_depend>tf2_msgs</exec_depend>  <!-- a ROS install's, or interfaces/tf2_msgs -->
  <exec_depend>kilobot_interfaces</exec_depend>  <!-- interfaces/kilobot_interfaces -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- Python libraries: rosdep keys where they exist (python3-*), pip keys otherwise (*-pip) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-pandas</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>  <!-- the trajectories GIF (also a matplotlib dependency) -->
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-lifelines-pip</exec_depend>
  <exec_depend>python3-pymoo-pip</exec_depend>
  <exec_depend>python3-markdown-it</exec_depend>  <!-- the study report's HTML -->
  <exec_depend>python3-pyarrow-pip</exec_depend>  <!-- study export to parquet (through pandas) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
