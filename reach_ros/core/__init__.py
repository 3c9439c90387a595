"""Pure numpy/scipy/highspy engine: grids, regions, systems, kernels, DP, LP, RBF, tables.

Nothing under this package imports rclpy (docs/design.md, section 2).
"""
