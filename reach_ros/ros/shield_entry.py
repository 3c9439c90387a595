"""Entry points of ``reach_shield`` and ``reach_lifecycle_shield``: the quiet signal handling
of :mod:`.signals` installed before numpy and rclpy are imported, then the node's ``main``."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from .signals import install


def main(argv: Sequence[str] | None = None) -> int:
    """``reach_shield``: the safety shield on cmd_vel (docs/node.md, "Shield")."""
    install("reach_shield")
    from .shield_node import main as shield_main

    return shield_main(argv)


def lifecycle_main(argv: Sequence[str] | None = None) -> int:
    """``reach_lifecycle_shield``: the managed shield (docs/node.md, "Shield")."""
    install("reach_lifecycle_shield")
    from .shield_lifecycle import main as shield_lifecycle_main

    return shield_lifecycle_main(argv)


if __name__ == "__main__":
    sys.exit(main())
