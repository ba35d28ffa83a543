<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cbc_perception</name>
  <version>0.1.0</version>
  <description>CBC perception: panorama stitching, robot detector, attention labels and U-Net visual attention, with their nodes.</description>
  <maintainer email="maintainers@cbc-swarm.org">CBC maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>cbc_msgs</exec_depend>
  <exec_depend>cbc_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- the detector and attention nets; rosdep installs it with pip -->
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
