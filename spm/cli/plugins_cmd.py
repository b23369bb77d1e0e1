"""``spm plugins [--json]``: every plugin, its distribution (pluggy's ``list_plugin_distinfo``),
the hooks it implements and what it registers."""

from __future__ import annotations

import argparse
from typing import Any

from spm.cli.common import print_json
from spm.plugins import load, plugin_infos


def add_parser(sub) -> None:
    p = sub.add_parser("plugins", help="list installed plugins and what they register")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    pm, registry = load()
    rows: list[dict[str, Any]] = []
    for info in plugin_infos(pm):
        callers = pm.get_hookcallers(pm.get_plugin(info.name)) or []
        rows.append(
            {
                "name": info.name,
                "distribution": info.distribution,
                "version": info.version,
                "builtin": info.builtin,
                "hooks": sorted(caller.name for caller in callers),
                "registers": registry.by_plugin(info.name),
            }
        )
    if args.json:
        print_json(rows)
        return 0
    for row in rows:
        origin = "builtin" if row["builtin"] else f"{row['distribution']} {row['version']}"
        print(f"{row['name']} ({origin})")
        for kind, names in row["registers"].items():
            print(f"  {kind}: {', '.join(names)}")
    return 0
