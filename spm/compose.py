"""Composition: ``use: lib/file.yaml#id`` in a phase or subtask list, with ``with:`` overrides.

A library file has ``spm: 1`` and a ``phases:`` and/or ``subtasks:`` list whose items have ids.
``use`` paths are relative to the file that contains them. A phase or subtask item that uses
another may also set other keys (e.g. ``id``, ``arm``, ``after``), which replace the included
ones; ``with:`` is merged into the included ``params`` (for a subtask) or, for a phase, is a
mapping from subtask id to params overrides. Missing files or ids and cycles are errors pointing
at the ``use`` line.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from spm.diagnostics import Diagnostic, did_you_mean, format_loc
from spm.yamlio import MarkedDict, MarkedList, read_yaml_file

LIB_KEYS = {"spm", "description", "phases", "subtasks"}


class Unresolved(MarkedDict):
    """Stands in for a ``use`` item that could not be resolved (its error is already reported)."""


UNRESOLVED = Unresolved()
LIST_FOR_KIND = {"phase": "phases", "subtask": "subtasks"}


def merge(base: Any, override: Any) -> Any:
    """Deep merge of mappings (``override`` wins); any other value is replaced."""
    if isinstance(base, dict) and isinstance(override, dict):
        out = copy.deepcopy(base)
        for key, value in override.items():
            out[key] = merge(out[key], value) if key in out else copy.deepcopy(value)
            if isinstance(out, MarkedDict) and isinstance(override, MarkedDict):
                out.key_marks[key] = override.key_mark_of(key)
                out.value_marks[key] = override.mark_of(key)
        return out
    return copy.deepcopy(override)


class Composer:
    """Expands ``use`` items; collects diagnostics in :attr:`errors`."""

    def __init__(self, root: Path, shown_root: Path):
        """``root``: the resolved folder of the workflow; ``shown_root``: that folder as the user named it."""
        self.errors: list[Diagnostic] = []
        self._files: dict[Path, Any] = {}
        self.root = root
        self.shown_root = shown_root

    def _display(self, path: Path) -> str:
        """``path`` as diagnostics show it: relative to the folder the user named, where possible."""
        if path.is_relative_to(self.root):
            return str(self.shown_root / path.relative_to(self.root))
        return str(path)

    def _relative_to(self, file: Path) -> str:
        """Says what a ``use`` path in ``file`` is relative to."""
        return f"a 'use' path is relative to the folder of the file it is written in, {self._display(file.parent)}/"

    def _library(self, path: Path) -> Any:
        if path not in self._files:
            value, errors = read_yaml_file(path, self._display(path))
            self.errors.extend(errors)
            if value is not None and not isinstance(value, MarkedDict):
                self.errors.append(Diagnostic.at(getattr(value, "mark", None), "", "a library file must be a mapping"))
                value = None
            if isinstance(value, MarkedDict):
                if value.get("spm") != 1:
                    self.errors.append(Diagnostic.at(value.mark_of("spm"), "spm", "a library file needs 'spm: 1'"))
                for key in value:
                    if key not in LIB_KEYS:
                        self.errors.append(
                            Diagnostic.at(value.key_mark_of(key), key, f"unknown key in a library file (allowed: {', '.join(sorted(LIB_KEYS))})")
                        )
            self._files[path] = value
        return self._files[path]

    def expand(self, items: Any, kind: str, file: Path, loc: tuple, stack: tuple = ()) -> Any:
        """Return ``items`` (a list of phases or subtasks) with every ``use`` resolved: ``items``
        itself if it has none, else a new list (the parsed document is never changed)."""
        if not isinstance(items, MarkedList):
            return items
        out: MarkedList | None = None
        for i, item in enumerate(items):
            expanded = item
            if isinstance(item, MarkedDict):
                if "use" in item:
                    expanded = self._resolve(item, kind, file, loc + (i,), stack)
                elif kind == "phase" and "subtasks" in item:
                    subtasks = self.expand(item["subtasks"], "subtask", file, loc + (i, "subtasks"), stack)
                    if subtasks is not item["subtasks"]:
                        expanded = copy.copy(item)
                        expanded["subtasks"] = subtasks
            if expanded is not item and out is None:  # the first change: copy what came before
                out = MarkedList(items[:i], mark=items.mark)
                out.item_marks = [items.mark_of(j) for j in range(i)]
            if out is not None:
                out.append(expanded)
                out.item_marks.append(items.mark_of(i))
        return items if out is None else out

    def _resolve(self, item: MarkedDict, kind: str, file: Path, loc: tuple, stack: tuple) -> Any:
        ref = item["use"]
        mark = item.mark_of("use")
        here = format_loc(loc + ("use",))
        if not isinstance(ref, str) or "#" not in ref:
            self.errors.append(Diagnostic.at(mark, here, "'use' must be 'PATH#ID' (e.g. lib/calot.yaml#retract_gallbladder)"))
            return UNRESOLVED
        rel, _, wanted = ref.partition("#")
        target = (file.parent / rel).resolve()
        key = (target, LIST_FOR_KIND[kind], wanted)
        if key in stack:
            chain = " -> ".join(f"{self._display(p)}#{i}" for p, _, i in (*stack, key))
            self.errors.append(Diagnostic.at(mark, here, f"'use' cycle: {chain}"))
            return UNRESOLVED
        if not target.is_file():
            self.errors.append(Diagnostic.at(mark, here, f"no such file: {rel} (looked for {self._display(target)}: {self._relative_to(file)})"))
            return UNRESOLVED
        lib = self._library(target)
        if not isinstance(lib, MarkedDict):
            self.errors.append(Diagnostic.at(mark, here, f"{rel} could not be read (see its errors)"))
            return UNRESOLVED
        listing = lib.get(LIST_FOR_KIND[kind])
        found = None
        if isinstance(listing, MarkedList):
            for candidate in listing:
                if isinstance(candidate, MarkedDict) and candidate.get("id") == wanted:
                    found = candidate
                    break
        if found is None:
            ids = [c.get("id") for c in listing or [] if isinstance(c, MarkedDict) and isinstance(c.get("id"), str)]
            self.errors.append(
                Diagnostic.at(mark, here, f"{rel} has no {kind} with id '{wanted}'{did_you_mean(wanted, ids)}")
            )
            return UNRESOLVED
        resolved = copy.deepcopy(found)
        if "use" in resolved:
            resolved = self._resolve(resolved, kind, target, loc, stack + (key,))
            if resolved is UNRESOLVED:
                return UNRESOLVED
        if kind == "phase" and isinstance(resolved, MarkedDict) and "subtasks" in resolved:
            resolved["subtasks"] = self.expand(resolved["subtasks"], "subtask", target, loc + ("subtasks",), stack + (key,))
        return self._override(resolved, item, kind, loc)

    def _override(self, resolved: Any, item: MarkedDict, kind: str, loc: tuple) -> Any:
        if not isinstance(resolved, MarkedDict):
            return resolved
        for k, v in item.items():
            if k in ("use", "with"):
                continue
            resolved[k] = copy.deepcopy(v)
            resolved.key_marks[k] = item.key_mark_of(k)
            resolved.value_marks[k] = item.mark_of(k)
        overrides = item.get("with")
        if overrides is None:
            return resolved
        wmark = item.mark_of("with")
        if not isinstance(overrides, MarkedDict):
            self.errors.append(Diagnostic.at(wmark, format_loc(loc + ("with",)), "'with' must be a mapping"))
            return resolved
        if kind == "subtask":
            resolved["params"] = merge(resolved.get("params", MarkedDict(mark=wmark)), overrides)
            resolved.value_marks.setdefault("params", wmark)
            return resolved
        subtasks = resolved.get("subtasks")
        by_id = {s["id"]: s for s in subtasks or [] if isinstance(s, MarkedDict) and isinstance(s.get("id"), str)}
        unresolved = any(isinstance(s, Unresolved) for s in subtasks or [])
        for sub_id, params in overrides.items():
            sub = by_id.get(sub_id)
            if sub is None and unresolved:
                continue  # it may be one of the subtasks whose 'use' failed, reported already
            if sub is None:
                self.errors.append(
                    Diagnostic.at(
                        overrides.key_mark_of(sub_id),
                        format_loc(loc + ("with", sub_id)),
                        f"the phase has no subtask '{sub_id}'{did_you_mean(str(sub_id), [str(k) for k in by_id])}",
                    )
                )
                continue
            sub["params"] = merge(sub.get("params", MarkedDict(mark=overrides.mark_of(sub_id))), params)
        return resolved
