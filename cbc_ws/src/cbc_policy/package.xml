<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cbc_policy</name>
  <version>0.1.0</version>
  <description>CBC learning and control: GVAE interaction-graph inference, relational-inference baselines, behavioural cloning, controller_node, evaluation, launcher and the CBC pipeline.</description>
  <maintainer email="maintainers@cbc-swarm.org">CBC maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>cbc_msgs</exec_depend>
  <exec_depend>cbc_sim</exec_depend>
  <exec_depend>cbc_perception</exec_depend>
  <exec_depend>cbc_estimation</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
