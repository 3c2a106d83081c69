<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sim_robot</name>
  <version>0.1.0</version>
  <description>Simulated Franka Panda with the HITL-TAMP task scenes, behaving like a ros2_control robot with a camera.</description>
  <maintainer email="maintainers@hitl-tamp.invalid">HITL-TAMP maintainers</maintainer>
  <license>Apache-2.0</license>

  <export>
    <build_type>ament_cargo</build_type>
  </export>
</package>
