"""The ``reach-ros`` command: compute, info, bench, reproduce, and the calls to a running node
(plan, query, set-map, recompute, status); one module per subcommand group."""

from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand modules; each defines ``register(subparsers)`` and sets ``func`` on its parser
SUBCOMMANDS = ("compute", "info", "bench", "reproduce", "node_calls")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="reach-ros",
        description="Probabilistic invariance, reachability and reach-avoid tables "
        "(Schmid & Lygeros) for ROS 2.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def ament_prefix_default() -> None:
    """Make the ament index of this install findable without a sourced ROS environment:
    where ``AMENT_PREFIX_PATH`` is unset and this interpreter's prefix holds the index (a
    venv or pip prefix), use that prefix."""
    import os

    if not os.environ.get("AMENT_PREFIX_PATH") and os.path.isdir(
            os.path.join(sys.prefix, "share", "ament_index")):
        os.environ["AMENT_PREFIX_PATH"] = sys.prefix


def main(argv: list[str] | None = None) -> int:
    from ..runtime import tune_allocator

    ament_prefix_default()
    tune_allocator()
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
