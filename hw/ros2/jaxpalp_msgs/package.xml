<?xml version="1.0"?>
<package format="3">
  <name>jaxpalp_msgs</name>
  <version>1.0.0</version>
  <description>Messages, services and the action of jaxpalp's palpation rig and run logs:
    the sweep record, the belief after each sweep, the session header and events, the
    tactile frames, and the rig interface (find zero, set stiffness, sweep, stop, status).</description>
  <maintainer email="jaxpalp@example.org">jaxpalp</maintainer>
  <license>MIT</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
