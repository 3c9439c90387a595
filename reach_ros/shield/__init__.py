"""A probabilistic safety shield on velocity commands (no rclpy below this package).

* :mod:`.query`: Q_h(x, u) of every table action at one cell, from the table's own one-step
  kernel (the expectation the DP maximised, one stencil product over one cell);
* :mod:`.rule`: the risk-budget rule for episodes (P(success) >= b_0 in the model) and the
  receding-horizon rule for indefinite operation;
* :mod:`.shield`: the shield itself: command checks, the step clock, minimal intervention;
* :mod:`.sim`: a closed-loop simulator of the noisy unicycle with continuous collision checks.

What the shield promises, and under which rule: docs/node.md, "Shield".
"""
