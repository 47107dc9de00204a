<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>prior_slam</name>
  <version>0.1.0</version>
  <description>
    Occupancy-grid FastSLAM that starts from the building's floor plan: wall extraction and an
    informative prior map (Georgiou, Anderson and Dodd, IJRR 2017), Kinect depth to LaserScan,
    bag replay and a launch-free bringup.
  </description>
  <maintainer email="maintainers@prior-slam.invalid">prior_slam maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- rosbags (bag reading and writing without rosbag2) comes from pip: requirements.txt -->

  <test_depend>python3-pytest</test_depend>
  <!-- hypothesis (fuzz tests) comes from pip: requirements.txt -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
