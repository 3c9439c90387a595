"""``reach-ros info FILE.npz | DIR.zarr [--verify]``: what a saved table holds."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..core.solvers.crop import crop_summary
from ..core.tables import TableFormatError, ValueTable


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="describe a saved table")
    p.add_argument("table", help="a .npz file or a chunked .zarr table written by "
                                 "'reach-ros compute --out'")
    p.add_argument("--json", action="store_true", help="print the metadata as JSON")
    p.add_argument("--verify", action="store_true",
                   help="chunked tables: read every chunk and check its checksum")
    p.set_defaults(func=run)


def _open(path: str, verify: bool):
    """The table at ``path``: a chunked table for a directory, else an ``.npz`` table."""
    if Path(path).is_dir():
        from ..core.chunked import ChunkedTable

        table = ChunkedTable(path)
        if verify:
            table.verify()
        return table
    return ValueTable.load(path)


def engine_line(metadata: dict) -> str:
    """The engine that computed a table and what ``compute.engine``'s rule said (tables
    written before the rule was recorded: the engine their method implies)."""
    ran = metadata.get("engine") or ("blocked" if metadata.get("method") == "dp-blocked"
                                     else "memory")
    rule = metadata.get("engine_rule")
    return ran + (f" (compute.engine rule: {rule})" if rule else "")


def run(args: argparse.Namespace) -> int:
    try:
        table = _open(args.table, args.verify)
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
    print(f"solved on    {crop_summary(m)}")
    print(f"engine       {engine_line(m)}")
    print(f"actions      {len(table.actions)} ({m.get('action_units', 'index')})")
    print(f"kernel       {m.get('kernel')}")
    print(f"system       {m.get('system')}")
    print(f"version      {m.get('package_version')}  hash {str(m.get('config_hash', ''))[:16]}")
    if hasattr(table, "kept_horizons"):
        kept = table.kept_horizons
        shown = kept if len(kept) <= 8 else [*kept[:4], "...", *kept[-2:]]
        print(f"storage      chunked, chunk {table.chunk} cells, V kept at {len(kept)} horizons "
              f"{shown}, {table.nbytes_on_disk() / 2**20:.1f} MiB on disk"
              + (", every chunk verified" if args.verify else ""))
    print("safe set     fraction with V_0 >= 0.5: {:.3f}   >= 0.9: {:.3f}   >= 0.99: {:.3f}".format(
        s["frac_safe_V0_ge_0.5"], s["frac_safe_V0_ge_0.9"], s["frac_safe_V0_ge_0.99"]))
    return 0
