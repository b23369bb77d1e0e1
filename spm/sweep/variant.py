"""A sample's workflow: the base document with the sampled and derived values set at dotted paths.

Paths: ``setup.scene.phantom.rotation_deg``; a number indexes a list
(``setup.scene.arms.psm1.position_mm.2``, ``procedure.phases.1.subtasks.2.params.jaw_open_deg``);
``subtasks.<id>.…`` is the subtask ``<id>`` wherever it is in the procedure. A subtask included
with ``use: FILE#ID`` (and no ``id`` of its own) is found by that ID too; its ``params.…`` go to
the item's ``with:`` (which the composition merges into the included params), other keys onto the
item (which replace the included ones).

The variant is written next to its run record, with the base workflow's relative file references
(``use:``, ``setup.cameras.*.calibration``, ``setup.hand_eye.*``) made absolute, so that it
validates from there.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any


class PathError(ValueError):
    """A dotted path that does not lead anywhere in the workflow."""


def _split(path: str) -> list[str | int]:
    if not path or any(not part for part in path.split(".")):
        raise PathError(f"'{path}' is not a dotted path (e.g. setup.scene.phantom.rotation_deg)")
    return [int(p) if p.isdigit() else p for p in path.split(".")]


def _subtask_items(doc: dict):
    phases = (doc.get("procedure") or {}).get("phases") or []
    for phase in phases:
        if isinstance(phase, dict):
            for item in phase.get("subtasks") or []:
                if isinstance(item, dict):
                    yield item


def _find_subtask(doc: dict, sub_id: str) -> dict:
    for item in _subtask_items(doc):
        own = item.get("id")
        used = str(item.get("use", "")).partition("#")[2] if "use" in item else None
        if own == sub_id or (own is None and used == sub_id):
            return item
    known = [i.get("id") or str(i.get("use", "")).partition("#")[2] for i in _subtask_items(doc)]
    raise PathError(f"no subtask '{sub_id}' in the workflow (subtasks: {', '.join(k for k in known if k)})")


def _start(doc: dict, parts: list[str | int], create: bool) -> tuple[Any, list[str | int], str]:
    """The container a path starts from, the rest of the path, and how to name what was walked."""
    if parts[0] == "subtasks" and len(parts) >= 3 and isinstance(parts[1], str):
        item = _find_subtask(doc, parts[1])
        rest = parts[2:]
        if "use" in item and rest[0] == "params":
            if create:
                item.setdefault("with", {})
            return item, ["with", *rest[1:]], f"subtasks.{parts[1]}"
        return item, rest, f"subtasks.{parts[1]}"
    return doc, parts, ""


def _walk(node: Any, part: str | int, where: str, create: bool) -> Any:
    if isinstance(node, list):
        if not isinstance(part, int) or not 0 <= part < len(node):
            raise PathError(f"{where or 'the document'} is a list of {len(node)}: '{part}' is not an index in it")
        return node[part]
    if isinstance(node, dict):
        if part not in node:
            if not create:
                raise PathError(f"{where or 'the document'} has no '{part}'")
            node[part] = {}
        return node[part]
    raise PathError(f"{where or 'the document'} is {node!r}, not a mapping or list: cannot go to '{part}'")


def _join(where: str, part: str | int) -> str:
    return f"{where}.{part}" if where else str(part)


def get_path(doc: dict, path: str) -> Any:
    """The value at ``path`` (a :class:`PathError` if there is none)."""
    node, rest, where = _start(doc, _split(path), create=False)
    for part in rest:
        node = _walk(node, part, where, create=False)
        where = _join(where, part)
    return node


def set_path(doc: dict, path: str, value: Any) -> None:
    """Set ``path`` to ``value`` in ``doc``, creating missing mappings (never list items)."""
    node, rest, where = _start(doc, _split(path), create=True)
    for part in rest[:-1]:
        node = _walk(node, part, where, create=True)
        where = _join(where, part)
    last = rest[-1]
    if isinstance(node, list):
        if not isinstance(last, int) or not 0 <= last < len(node):
            raise PathError(f"{where or 'the document'} is a list of {len(node)}: '{last}' is not an index in it")
    elif not isinstance(node, dict):
        raise PathError(f"{where or 'the document'} is {node!r}, not a mapping or list: cannot set '{last}'")
    node[last] = copy.deepcopy(value)


def substitute(value: Any, values: dict[str, Any]) -> Any:
    """``$name`` strings (anywhere in lists and mappings) replaced by the sampled value ``name``."""
    if isinstance(value, str) and value.startswith("$") and len(value) > 1:
        name = value[1:]
        if name not in values:
            raise KeyError(name)
        return copy.deepcopy(values[name])
    if isinstance(value, list):
        return [substitute(v, values) for v in value]
    if isinstance(value, dict):
        return {k: substitute(v, values) for k, v in value.items()}
    return value


def absolute_references(doc: dict, base_dir: Path) -> dict:
    """``doc`` with its relative ``use:`` paths, camera calibrations and hand-eye files made
    absolute against ``base_dir`` (the base workflow's folder)."""
    base_dir = Path(base_dir).resolve()

    def fix(rel: str) -> str:
        path = Path(rel)
        return rel if path.is_absolute() else str(base_dir / path)

    def fix_use(node: Any) -> None:
        if isinstance(node, dict):
            if isinstance(node.get("use"), str) and "#" in node["use"]:
                file, _, ident = node["use"].partition("#")
                node["use"] = f"{fix(file)}#{ident}"
            for v in node.values():
                fix_use(v)
        elif isinstance(node, list):
            for v in node:
                fix_use(v)

    fix_use(doc.get("procedure"))
    setup = doc.get("setup")
    if not isinstance(setup, dict):
        setup = {}
    for cam in (setup.get("cameras") or {}).values():
        if isinstance(cam, dict) and isinstance(cam.get("calibration"), str):
            cam["calibration"] = fix(cam["calibration"])
    hand_eye = setup.get("hand_eye")
    if isinstance(hand_eye, dict):
        for arm, file in list(hand_eye.items()):
            if isinstance(file, str):
                hand_eye[arm] = fix(file)
    return doc
