"""``reach-ros info FILE.npz``: what a saved table holds."""

from __future__ import annotations

import argparse
import json
import sys

from ..core.tables import TableFormatError, ValueTable


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="describe a saved table")
    p.add_argument("table", help="a .npz file written by 'reach-ros compute --out'")
    p.add_argument("--json", action="store_true", help="print the metadata as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        table = ValueTable.load(args.table)
    except TableFormatError as exc:
        print(f"reach-ros: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"metadata": table.metadata, "summary": table.summary()}, indent=2))
        return 0
    s = table.summary()
    m = table.metadata
    print(f"file         {args.table}")
    print(f"problem      {s['problem']}  horizon N = {s['horizon']}  method {m.get('method')}")
    print(f"grid         {m.get('grid')}")
    print(f"actions      {len(table.actions)} ({m.get('action_units', 'index')})")
    print(f"kernel       {m.get('kernel')}")
    print(f"system       {m.get('system')}")
    print(f"version      {m.get('package_version')}  hash {str(m.get('config_hash', ''))[:16]}")
    print("safe set     fraction with V_0 >= 0.5: {:.3f}   >= 0.9: {:.3f}   >= 0.99: {:.3f}".format(
        s["frac_safe_V0_ge_0.5"], s["frac_safe_V0_ge_0.9"], s["frac_safe_V0_ge_0.99"]))
    return 0
