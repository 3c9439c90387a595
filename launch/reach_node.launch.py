"""Launch ``reach_node`` on a parameters file (default: the shipped ``paper_room.yaml``).

    ros2 launch reach_ros reach_node.launch.py
    ros2 launch reach_ros reach_node.launch.py params_file:=/path/to/site.yaml namespace:=robot1

Needs a ROS 2 installation (``launch`` and ``launch_ros`` are not on PyPI); in the project venv
start ``reach_node --ros-args --params-file ...`` instead (docs/node.md, "Running it").
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "reach_ros"
EXECUTABLE = "reach_node"
DEFAULT_PARAMS = "paper_room.yaml"


def generate_launch_description() -> LaunchDescription:
    """One ``reach_node`` with the parameters file, name and namespace given as arguments."""
    default_params = PathJoinSubstitution([FindPackageShare(PACKAGE), "config", DEFAULT_PARAMS])
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS 2 parameters file of the node"),
        DeclareLaunchArgument("node_name", default_value=EXECUTABLE,
                              description="name of the node"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace"),
        Node(package=PACKAGE, executable=EXECUTABLE, name=LaunchConfiguration("node_name"),
             namespace=LaunchConfiguration("namespace"), output="screen",
             parameters=[LaunchConfiguration("params_file")]),
    ])
