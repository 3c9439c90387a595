"""Entry points of ``reach_node`` and ``reach_lifecycle_node``.

The executables start here and install the quiet SIGINT/SIGTERM handling of
:mod:`reach_ros.ros.signals` *before* numpy, scipy and rclpy are imported, then import the
node. This module imports nothing heavy and nothing that imports it back: the nodes take the
signal phases from :mod:`~reach_ros.ros.signals`, not from here.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from .signals import install


def main(argv: Sequence[str] | None = None) -> int:
    """``reach_node``: the plain node (the default executable)."""
    install("reach_node")
    from .node import main as node_main

    return node_main(argv)


def lifecycle_main(argv: Sequence[str] | None = None) -> int:
    """``reach_lifecycle_node``: the managed (lifecycle) node."""
    install("reach_lifecycle_node")
    from .lifecycle import main as lifecycle_node_main

    return lifecycle_node_main(argv)


if __name__ == "__main__":
    sys.exit(main())
