"""The ROS 2 shell around the core engine: the ``reach_node`` node and its helpers.

rclpy is imported by :mod:`~reach_ros.ros.node`, :mod:`~reach_ros.ros.lifecycle`,
:mod:`~reach_ros.ros.server`, :mod:`~reach_ros.ros.params` and :mod:`~reach_ros.ros.spinner`
(and by :mod:`~reach_ros.ros.signals` only on its shutdown watchdog's path);
:mod:`~reach_ros.ros.convert` and :mod:`~reach_ros.ros.headings` use the ROS message types. The
request logic (:mod:`~reach_ros.ros.layers`, :mod:`~reach_ros.ros.queries`,
:mod:`~reach_ros.ros.plan`), the background :mod:`~reach_ros.ros.worker` and the entry points
(:mod:`~reach_ros.ros.entry`) are plain Python, testable without a ROS graph.
"""
