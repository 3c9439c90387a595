"""Entry point of ``reach_shield``: the quiet signal handling of :mod:`.entry` installed before
numpy and rclpy are imported, then :func:`reach_ros.ros.shield_node.main`."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from . import entry


def main(argv: Sequence[str] | None = None) -> int:
    """``reach_shield``: the safety shield on cmd_vel (docs/node.md, "Shield")."""
    entry.install("reach_shield")
    from .shield_node import main as shield_main

    return shield_main(argv)


if __name__ == "__main__":
    sys.exit(main())
