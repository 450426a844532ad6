<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lhd_smpc</name>
  <version>0.1.0</version>
  <description>
    Switching model predictive path tracking for center-articulated (Load-Haul-Dump) vehicles
    under wheel slip, after Nayl, Nikolakopoulos and Gustafsson (MED 2012): path planner, error
    transform, EKF slip estimator, switching MPC and a kinematic simulator.
  </description>
  <maintainer email="maintainers@lhd-smpc.org">lhd_smpc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Not in the rosdep database: installed with pip, see README "ROS machines". -->
  <!-- osqp (PyPI osqp), filterpy (PyPI filterpy), rosbags (PyPI rosbags) -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
