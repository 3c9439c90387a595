"""Pure numpy/scipy/highspy engine: grids, regions, problems, tables, and the families
``systems/`` (the models and what each supports), ``kernels/`` (transition operators),
``solvers/`` (DP, LP, RBF, blocked DP) and ``bounds/`` (sound bounds and the robust DP).

Nothing under this package imports rclpy (docs/design.md, section 2, has the file map).
"""
