"""``spm describe NAME [--json]``: docs, params schema and (for subtasks) the state machine."""

from __future__ import annotations

import argparse
import json
import sys

from spm.cli.common import UsageError, print_json
from spm.diagnostics import did_you_mean
from spm.plugins import get_registry


def add_parser(sub) -> None:
    p = sub.add_parser("describe", help="show a subtask, primitive, backend or perception component")
    p.add_argument("name")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _fields(schema: dict) -> list[str]:
    props = schema.get("properties", {})
    required = set(schema.get("required", []))
    lines = []
    for name, prop in props.items():
        kind = prop.get("type") or " | ".join(a.get("type", a.get("$ref", "?").split("/")[-1]) for a in prop.get("anyOf", [])) or prop.get("$ref", "?").split("/")[-1]
        if "enum" in prop:
            kind = " | ".join(map(str, prop["enum"]))
        if name in required:
            default = "required"
        elif "default" in prop:
            default = f"default {json.dumps(prop['default'])}"
        else:
            default = "defaults: spm describe --json"
        lines.append(f"  {name}: {kind} ({default})")
        if prop.get("description"):
            lines.append(f"      {prop['description']}")
    return lines


def run(args: argparse.Namespace) -> int:
    registry = get_registry()
    entries = registry.find(args.name)
    if not entries:
        every = [n for kind in ("subtask", "primitive", "backend", "perception") for n in registry.names(kind)]
        raise UsageError(f"nothing is registered as '{args.name}'{did_you_mean(args.name, every)}")
    docs = []
    for entry in entries:
        info = entry.component.describe()
        info["plugin"] = entry.plugin
        docs.append(info)
    if args.json:
        print_json(docs[0] if len(docs) == 1 else docs)
        return 0
    out = sys.stdout
    for info in docs:
        out.write(f"{info['kind']} {info['name']}  (plugin {info['plugin']})\n  {info['summary']}\n\n")
        if info.get("doc"):
            out.write(info["doc"] + "\n\n")
        out.write("params:\n" + ("\n".join(_fields(info["params_schema"])) or "  (none)") + "\n")
        if "capabilities" in info:
            out.write(f"\ncapabilities: {', '.join(info['capabilities'])}\n")
        if "state_machine" in info:
            out.write("\nstate machine (Mermaid):\n```mermaid\n" + info["state_machine"].strip() + "\n```\n")
        out.write("\n")
    return 0
