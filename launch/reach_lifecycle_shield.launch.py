"""Launch the managed ``reach_lifecycle_shield`` (unconfigured at start, for Nav2's lifecycle
manager or ``ros2 lifecycle set /reach_shield configure``) on a parameters file.

    ros2 launch reach_ros reach_lifecycle_shield.launch.py params_file:=/path/to/site.yaml

Until it is active, the shield answers every command with zero velocity (docs/node.md,
"Shield"). Needs a ROS 2 installation (``launch`` and ``launch_ros`` are not on PyPI).
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "reach_ros"
EXECUTABLE = "reach_lifecycle_shield"
DEFAULT_PARAMS = "unicycle_room.yaml"


def generate_launch_description() -> LaunchDescription:
    """One managed shield named ``reach_shield`` (a name for Nav2's ``node_names``)."""
    default_params = PathJoinSubstitution([FindPackageShare(PACKAGE), "config", DEFAULT_PARAMS])
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS 2 parameters file of the shield"),
        DeclareLaunchArgument("node_name", default_value="reach_shield",
                              description="name of the node"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace"),
        LifecycleNode(package=PACKAGE, executable=EXECUTABLE,
                      name=LaunchConfiguration("node_name"),
                      namespace=LaunchConfiguration("namespace"), output="screen",
                      parameters=[LaunchConfiguration("params_file")]),
    ])
