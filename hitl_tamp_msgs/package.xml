<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hitl_tamp_msgs</name>
  <version>0.1.0</version>
  <description>
    HITL-TAMP interfaces: object states, TAMP literals and plans, task state, segments, fleet
    status; the PlanTamp, ResetScene, EnqueueRobot and ReleaseRobot services; the RunEpisode
    action. Built with rosidl for C++/Python; the Rust crate of the same name generates its
    types from the same files.
  </description>
  <maintainer email="maintainers@example.invalid">HITL-TAMP maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <!-- rosidl needs action_msgs (and through it unique_identifier_msgs) for .action files. -->
  <depend>action_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>std_msgs</depend>
  <depend>trajectory_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
