"""The ROS 2 shell around the core engine: the ``reach_node`` node and its helpers.

Only :mod:`reach_ros.ros.node`, :mod:`reach_ros.ros.server`, :mod:`reach_ros.ros.convert` and
:mod:`reach_ros.ros.params` import rclpy; the request logic (:mod:`~reach_ros.ros.layers`,
:mod:`~reach_ros.ros.queries`, :mod:`~reach_ros.ros.plan`) and the background
:mod:`~reach_ros.ros.worker` are plain Python, testable without a ROS graph.
"""
