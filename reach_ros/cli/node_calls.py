"""``reach-ros plan | query | set-map | recompute | status``: call a running ``reach_node``.

The ``ros2`` command line is not on PyPI, so a project venv has no ``ros2 service call``;
these subcommands do what the docs' ``ros2`` examples do, through
:class:`reach_ros.client.ReachClient` (docs/node.md lists both side by side)::

    reach-ros plan 25.5 10.5 [--horizon 20] [--yaw 1.57]   # ~/<problem>/get_plan
    reach-ros query 'safe_set?p=0.99&horizon=20' [--out omega.yaml]   # ~/<problem>/query_map
    reach-ros set-map config/paper_room_map.yaml     # ~/set_map from a map_server YAML + PGM
    reach-ros recompute                              # ~/recompute
    reach-ros status                                 # the node's /diagnostics status

Every command takes ``--node`` (default ``/reach_node``), ``--problem`` (default: the node's
first) and ``--timeout``. Exit status 0 on success, 1 when the node refuses or cannot be
reached (the reason on stderr), 2 for a bad map file.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np


def _common(p: argparse.ArgumentParser, problem: bool = True) -> None:
    p.add_argument("--node", default="/reach_node", help="the node (default /reach_node)")
    if problem:
        p.add_argument("--problem", help="problem served by the node (default: its first)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds per call (default 10)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="optimal action and nominal plan from a pose (get_plan)")
    p.add_argument("x", type=float)
    p.add_argument("y", type=float)
    p.add_argument("--horizon", type=int, help="steps remaining (default: default_horizon)")
    p.add_argument("--yaw", type=float,
                   help="start heading, rad (REP 103): (x, y, yaw) tables plan from it")
    _common(p)
    p.set_defaults(func=run_plan)

    p = sub.add_parser("query", help="a map layer at any horizon / threshold (query_map)")
    p.add_argument("url", help="e.g. 'safe_set?p=0.99&horizon=20' or 'risk?horizon=40'")
    p.add_argument("--out", help="write the layer as a map_server YAML + PGM")
    _common(p)
    p.set_defaults(func=run_query)

    p = sub.add_parser("set-map", help="a map_server map (YAML + PGM) becomes the environment")
    p.add_argument("map_yaml", help="map_server YAML file (its image: a PGM)")
    _common(p, problem=False)
    p.set_defaults(func=run_set_map)

    p = sub.add_parser("recompute", help="rebuild the node's tables (recompute)")
    _common(p, problem=False)
    p.set_defaults(func=run_recompute)

    p = sub.add_parser("status", help="the node's /diagnostics status")
    _common(p, problem=False)
    p.set_defaults(func=run_status)


def _client(args: argparse.Namespace):
    from ..client import ReachClient

    return ReachClient(problem=getattr(args, "problem", None), node_name=args.node,
                       timeout=args.timeout)


def _fail(exc: Exception) -> int:
    print(f"reach-ros: error: {exc}", file=sys.stderr)
    return 1


def run_plan(args: argparse.Namespace) -> int:
    from ..client import ReachClientError

    try:
        with _client(args) as reach:
            plan = reach.plan(args.x, args.y, args.horizon, args.yaw)
    except (ReachClientError, ValueError) as exc:
        return _fail(exc)
    action = plan.action
    if args.yaw is not None:
        print(f"start yaw    {args.yaw:.4f} rad (an (x, y, yaw) table: every pose's yaw is the "
              "robot's; an (x, y) table ignores it and gives the action's)")
    elif action is None:
        print("action       none: no action matters here (one-pose plan)")
    else:
        print(f"action       yaw {action:.4f} rad ({math.degrees(action):.1f} deg)")
    print(f"plan         {len(plan.points)} poses")
    print("  i      t_s        x        y   yaw_rad")
    for i, ((x, y), yaw, t) in enumerate(zip(plan.points, plan.yaws, plan.stamps)):
        print(f"{i:3d} {t:8.2f} {x:8.3f} {y:8.3f} {yaw:9.4f}")
    return 0


def run_query(args: argparse.Namespace) -> int:
    from ..client import ReachClientError
    from ..mapio import OccupancyMap, write_map_yaml
    from ..ros.convert import grid_from_info

    try:
        with _client(args) as reach:
            msg = reach.query(args.url)
            problem = reach.problem
    except ReachClientError as exc:
        return _fail(exc)
    info = msg.info
    data = np.asarray(msg.data, np.int8).reshape(info.height, info.width)
    print(f"layer        {problem}/{args.url} in frame '{msg.header.frame_id}'")
    print(f"grid         {info.width} x {info.height} cells of {info.resolution:g} m, origin "
          f"({info.origin.position.x:g}, {info.origin.position.y:g})")
    print(f"cells        0: {int(np.sum(data == 0))}, 100: {int(np.sum(data == 100))}, "
          f"between: {int(np.sum((data > 0) & (data < 100)))}, mean {float(data.mean()):.2f}")
    if args.out:
        path = write_map_yaml(args.out, OccupancyMap(data.copy(), grid_from_info(info)))
        print(f"wrote        {path} (+ {path.with_suffix('.pgm').name})")
    return 0


def run_set_map(args: argparse.Namespace) -> int:
    from ..client import ReachClientError
    from ..mapio import MapFormatError, load_map_yaml

    try:
        occupancy = load_map_yaml(args.map_yaml)
    except MapFormatError as exc:
        print(f"reach-ros: error: {exc}", file=sys.stderr)
        return 2
    try:
        with _client(args) as reach:
            reach.set_map(occupancy)
    except ReachClientError as exc:
        return _fail(exc)
    g = occupancy.grid
    print(f"set_map      accepted {g.counts[0]} x {g.counts[1]} map at {g.resolution[0]:g} m; "
          "the node recomputes in the background (reach-ros status shows the generation)")
    return 0


def run_recompute(args: argparse.Namespace) -> int:
    from ..client import ReachClientError

    try:
        with _client(args) as reach:
            print(f"recompute    {reach.recompute()}")
    except ReachClientError as exc:
        return _fail(exc)
    return 0


def run_status(args: argparse.Namespace) -> int:
    from ..client import ReachClientError

    try:
        with _client(args) as reach:
            status = reach.status()
    except ReachClientError as exc:
        return _fail(exc)
    level = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}.get(status["level"], status["level"])
    print(f"status       {level}: {status['message']}")
    for key, value in status["values"].items():
        print(f"  {key:<18} {value}")
    return 0
