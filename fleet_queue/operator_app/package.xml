<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>operator_app</name>
  <version>0.1.0</version>
  <description>The operator's phone page: an HTTPS page and WebSocket served by a node that turns touch, tilt and keys into /operator/* commands.</description>
  <maintainer email="maintainers@hitl-tamp.invalid">HITL-TAMP maintainers</maintainer>
  <license>Apache-2.0</license>

  <export>
    <build_type>ament_cargo</build_type>
  </export>
</package>
