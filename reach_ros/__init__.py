"""reach_ros: probabilistic reachability tables for ROS 2."""

__version__ = "0.1.0"
