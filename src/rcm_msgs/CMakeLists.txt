# The stack's one custom interface: the critic's scoring service. Messages stay standard
# (common_interfaces); a service needs its own type, since none in common_interfaces carries arrays.
cmake_minimum_required(VERSION 3.16)
project(rcm_msgs)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME} "srv/ScoreTrajectory.srv" DEPENDENCIES std_msgs)
ament_export_dependencies(rosidl_default_runtime)
ament_package()
