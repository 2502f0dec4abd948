<?xml version="1.0"?>
<package format="3">
  <name>nav2_msgs</name>
  <version>1.4.2</version>
  <description>Test-only subset of Nav2's nav2_msgs (Route Server types) for knowmesh's real-ROS 2 interop tests. Field definitions identical to ros-navigation/navigation2 nav2_msgs on branch kilted (71a1d84f49dc48e226c96619188ee12054824ff3), so type names and RIHS01 hashes match.</description>
  <maintainer email="tests@knowmesh.example">knowmesh tests</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>action_msgs</depend>
  <depend>unique_identifier_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
