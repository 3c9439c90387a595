"""The ``reach-ros`` command: compute, info, bench (and more subcommands, one module each)."""

from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand modules; each defines ``register(subparsers)`` and sets ``func`` on its parser
SUBCOMMANDS = ("compute", "info", "bench", "reproduce")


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


def main(argv: list[str] | None = None) -> int:
    from ..runtime import tune_allocator

    tune_allocator()
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
