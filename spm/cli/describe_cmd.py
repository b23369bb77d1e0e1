"""``spm describe NAME [--json]``: docs, params schema and (for subtasks) the state machine."""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import textwrap

from spm.cli.common import UsageError, print_json
from spm.diagnostics import did_you_mean
from spm.plugins import get_registry


def add_parser(sub) -> None:
    p = sub.add_parser("describe", help="show a subtask, primitive, backend or perception component")
    p.add_argument("name")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _number(value: float) -> str:
    return json.dumps(value)


def _bounds(prop: dict) -> str:
    """A number's or a string's constraints: ``> 0, <= 1``, ``length 1-20``, ``matching ^[a-z]$``."""
    parts = [f"{op} {_number(prop[key])}" for key, op in (("exclusiveMinimum", ">"), ("minimum", ">="), ("exclusiveMaximum", "<"), ("maximum", "<=")) if key in prop]
    if "multipleOf" in prop:
        parts.append(f"a multiple of {_number(prop['multipleOf'])}")
    lo, hi = prop.get("minLength"), prop.get("maxLength")
    if lo is not None or hi is not None:
        parts.append(f"length {_count(lo, hi)}")
    if "pattern" in prop:
        parts.append(f"matching {prop['pattern']}")
    return ", ".join(parts)


def _count(lo: int | None, hi: int | None) -> str:
    if lo == hi:
        return str(lo)
    if lo is not None and hi is not None:
        return f"{lo}-{hi}"
    return f"at least {lo}" if lo is not None else f"at most {hi}"


def _ref_name(ref: str) -> str:
    return ref.split("/")[-1]


def type_text(prop: dict) -> str:
    """A JSON-schema property as a reader wants it: its type with its constraints, e.g.
    ``number > 0``, ``[number, number, number]`` (a vector of 3), ``list of string (at least 1)``,
    ``number >= 0, <= 1 | null``, ``phase_end | never``, or a model's name."""
    if "$ref" in prop:
        return _ref_name(prop["$ref"])
    if "enum" in prop:
        return " | ".join(map(str, prop["enum"]))
    if "const" in prop:
        return json.dumps(prop["const"])
    for key in ("anyOf", "oneOf", "allOf"):
        if key in prop:
            return (" & " if key == "allOf" else " | ").join(type_text(p) for p in prop[key])
    kind = prop.get("type", "any")
    if kind == "array":
        item = type_text(prop["items"]) if prop.get("items") else "any"
        lo, hi = prop.get("minItems"), prop.get("maxItems")
        if lo is not None and lo == hi and 0 < lo <= 4:
            return "[" + ", ".join([item] * lo) + "]"
        if lo is None and hi is None:
            return f"list of {item}"
        count = _count(lo, hi)
        return f"list of {item} ({count} item{'' if count.split()[-1] == '1' else 's'})"
    if kind == "object" and "additionalProperties" in prop and isinstance(prop["additionalProperties"], dict):
        return f"mapping of {type_text(prop['additionalProperties'])}"
    bounds = _bounds(prop)
    return f"{kind} {bounds}" if bounds else str(kind)


def _model_of(prop: dict, defs: dict) -> dict | None:
    """The model (a ``$defs`` entry) a property is, or holds a list or mapping of, alone or as
    the only non-null choice: its fields are shown under the property."""
    choices = [p for p in prop.get("anyOf", prop.get("allOf", [prop])) if p.get("type") != "null" and "const" not in p and "enum" not in p]  # a model or a keyword (line: operator): the model's fields
    if len(choices) != 1:
        return None
    (choice,) = choices
    inner = choice.get("items") if choice.get("type") == "array" else choice.get("additionalProperties") if choice.get("type") == "object" else choice
    if isinstance(inner, dict) and "$ref" in inner:
        return defs.get(_ref_name(inner["$ref"]))
    return None


def _described(text: str, indent: str) -> list[str]:
    return textwrap.indent(inspect.cleandoc(text), indent).splitlines()


def _fields(schema: dict, defs: dict | None = None, indent: str = "  ", inside: tuple[str | None, ...] = ()) -> list[str]:
    """One line per field (type, constraints, required or default) and its description below;
    the fields of a nested model indented under it (``inside``: the models around, not shown
    again if a model contains itself)."""
    defs = schema.get("$defs", {}) if defs is None else defs
    if "$ref" in schema and "properties" not in schema:  # a model that contains itself is in $defs too
        schema = defs.get(_ref_name(schema["$ref"]), {})
        inside = (*inside, schema.get("title"))
    props = schema.get("properties", {})
    required = set(schema.get("required", []))
    lines = []
    for name, prop in props.items():
        model = _model_of(prop, defs)
        if name in required:
            default = "required"
        elif "default" in prop:
            default = f"default {json.dumps(prop['default'])}"
        else:
            default = "optional" if model is not None else "default: spm describe --json"
        lines.append(f"{indent}{name}: {type_text(prop)} ({default})")
        description = prop.get("description") or (model or {}).get("description")
        if description:
            lines += _described(description, indent + "    ")
        if model is not None and model.get("title") not in inside:
            lines += _fields(model, defs, indent + "  ", (*inside, model.get("title")))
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
        info["doc"] = inspect.cleandoc(info.get("doc") or "")  # a docstring's lines after the first are indented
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
