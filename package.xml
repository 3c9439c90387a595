<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>reach_ros</name>
  <version>0.1.0</version>
  <description>
    Probabilistic reachability, invariance and reach-avoid tables for discrete-time stochastic
    systems (dynamic programming and linear programming, after Schmid and Lygeros), computed
    once and served to a ROS 2 stack as maps, safe sets and optimal-action lookups.
  </description>
  <maintainer email="maintainers@reach-ros.invalid">reach_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- the shipped launch files (share/reach_ros/launch); not needed to run the executables -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!--
    pip dependencies (no rosdep key is relied on): highspy (the HiGHS LP solver's Python
    bindings), dask, distributed and zarr (the blocked DP of large sites and its chunked
    tables), declared in setup.py's install_requires and pinned in requirements.txt
    (`pip install -r requirements.txt`). Optional pip extras: plot (matplotlib), bench (stormpy).
  -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
