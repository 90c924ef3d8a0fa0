<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.1.0</version>
  <description>Upstream tf2_msgs' TFMessage (ROS 2 Jazzy, same name and definition), built here
    only where no ROS install provides tf2_msgs: the PyPI wheel set lacks it. Only the message:
    upstream's FrameGraph service and LookupTransform action are left out.</description>
  <maintainer email="maintainers@example.org">kilobot_swarm maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
