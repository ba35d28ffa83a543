<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cbc_estimation</name>
  <version>0.1.0</version>
  <description>CBC estimation: pseudo-linear Kalman filters (PLKF), one per tracked neighbour, with track management and estimator_node.</description>
  <maintainer email="maintainers@cbc-swarm.org">CBC maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>cbc_msgs</exec_depend>
  <exec_depend>cbc_sim</exec_depend>
  <!-- cbc bench plkf only: the detector measurements -->
  <exec_depend>cbc_perception</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- the PLKF (filterpy.kalman); rosdep installs it with pip -->
  <exec_depend>python3-filterpy-pip</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
