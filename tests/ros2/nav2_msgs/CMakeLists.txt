cmake_minimum_required(VERSION 3.16)
project(nav2_msgs)

# Test-only subset of Nav2's nav2_msgs: only the Route Server types knowmesh
# speaks, plus what they reference. Nav2's own CMakeLists also needs
# nav2_common and geographic_msgs (not on PyPI); none of these types uses them.
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(nav_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/EdgeCost.msg"
  "msg/RouteNode.msg"
  "msg/RouteEdge.msg"
  "msg/Route.msg"
  "srv/DynamicEdges.srv"
  "action/ComputeAndTrackRoute.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs nav_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
