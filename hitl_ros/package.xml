<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hitl_ros</name>
  <version>0.1.0</version>
  <description>Shared ROS 2 node glue: --ros-args parsing, parameters, domain id, QoS presets, isolated contexts, message conversions.</description>
  <maintainer email="maintainers@hitl-tamp.invalid">HITL-TAMP maintainers</maintainer>
  <license>Apache-2.0</license>

  <export>
    <build_type>ament_cargo</build_type>
  </export>
</package>
