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
import re
import stat
from pathlib import Path
from typing import Any

from spm.diagnostics import Diagnostic, did_you_mean, format_loc
from spm.load.yamlio import MarkedDict, MarkedList, read_yaml_file

LIB_KEYS = {"spm", "description", "phases", "subtasks"}

_DECLARES_LIBRARY = re.compile(rb"^spm:[ \t]*1[ \t]*(?:#[^\n]*)?\r?$", re.MULTILINE)
"""A line ``spm: 1`` at the top level: a file that means to be a library, whose own errors are shown."""


class NotALibrary(MarkedDict):
    """Stands in for a file that is not a workflow library: nothing of it is shown to the user."""


NOT_A_LIBRARY = NotALibrary()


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
                out.set_marks(key, override.key_mark_of(key), override.mark_of(key))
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
        """The parsed library at ``path``; None if it could not be read (its errors reported),
        :data:`NOT_A_LIBRARY` if it is no workflow library (a mapping with ``spm: 1``), of which
        nothing is reported: a ``use:`` may name any file, whose content must not leak."""
        if path not in self._files:
            value, errors = read_yaml_file(path, self._display(path))
            if not _is_library(value):
                self._files[path] = value = None if errors and _declares_library(path) else NOT_A_LIBRARY
            if value is NOT_A_LIBRARY:
                return value
            self.errors.extend(errors)
            if isinstance(value, MarkedDict):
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
                out = MarkedList(mark=items.mark)
                for j in range(i):
                    out.add(items[j], items.mark_of(j))
            if out is not None:
                out.add(expanded, items.mark_of(i))
        return items if out is None else out

    def _resolve(self, item: MarkedDict, kind: str, file: Path, loc: tuple, stack: tuple) -> Any:
        ref = item["use"]
        mark = item.mark_of("use")
        here = format_loc(loc + ("use",))
        if not isinstance(ref, str) or "#" not in ref:
            self.errors.append(Diagnostic.at(mark, here, "'use' must be 'PATH#ID' (e.g. lib/calot.yaml#retract_gallbladder)"))
            return UNRESOLVED
        rel, _, wanted = ref.partition("#")
        target = _target(file, rel)
        if isinstance(target, str):
            self.errors.append(Diagnostic.at(mark, here, f"cannot read {rel}: {target}"))
            return UNRESOLVED
        key = (target, LIST_FOR_KIND[kind], wanted)
        if key in stack:
            chain = " -> ".join(f"{self._display(p)}#{i}" for p, _, i in (*stack, key))
            self.errors.append(Diagnostic.at(mark, here, f"'use' cycle: {chain}"))
            return UNRESOLVED
        unreadable = _not_a_file(target)
        if unreadable == "missing":
            self.errors.append(Diagnostic.at(mark, here, f"no such file: {rel} (looked for {self._display(target)}: {self._relative_to(file)})"))
            return UNRESOLVED
        if unreadable:
            self.errors.append(Diagnostic.at(mark, here, f"cannot read {rel}: {unreadable}"))
            return UNRESOLVED
        lib = self._library(target)
        if lib is NOT_A_LIBRARY:
            self.errors.append(Diagnostic.at(mark, here, f"{rel} is not a workflow library (a YAML mapping with 'spm: 1')"))
            return UNRESOLVED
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
            ids = [cid for c in listing or [] if isinstance(c, MarkedDict) and isinstance(cid := c.get("id"), str)]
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
            resolved.set(k, copy.deepcopy(v), item.key_mark_of(k), item.mark_of(k))
        overrides = item.get("with")
        if overrides is None:
            return resolved
        wmark = item.mark_of("with")
        if not isinstance(overrides, MarkedDict):
            self.errors.append(Diagnostic.at(wmark, format_loc(loc + ("with",)), "'with' must be a mapping"))
            return resolved
        if kind == "subtask":
            resolved["params"] = merge(resolved.get("params", MarkedDict(mark=wmark)), overrides)
            if not resolved.has_marks("params"):
                resolved.set_marks("params", resolved.mark, wmark)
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


def _is_library(value: Any) -> bool:
    """A mapping with ``spm: 1`` (the integer: ``true`` and ``1.0`` are not)."""
    return isinstance(value, MarkedDict) and type(value.get("spm")) is int and value["spm"] == 1


def _declares_library(path: Path) -> bool:
    """Whether the file at ``path`` has a line ``spm: 1``, so that its errors are its author's
    to see (they may quote it); any other file's are not shown."""
    try:
        with path.open("rb") as f:
            return _DECLARES_LIBRARY.search(f.read(1 << 20)) is not None
    except OSError:
        return False


def _target(file: Path, rel: str) -> Path | str:
    """The file a ``use`` path ``rel`` written in ``file`` names, resolved; or why it cannot be."""
    if "\0" in rel:
        return "a path cannot contain a NUL character"
    try:
        return (file.parent / rel).resolve()
    except RuntimeError:  # Python < 3.13 on a symlink loop
        return "a loop of symbolic links"
    except (OSError, ValueError) as exc:
        return getattr(exc, "strerror", None) or str(exc)


def _not_a_file(path: Path) -> str | None:
    """None if ``path`` is a regular file; "missing" if nothing is there (or a folder on the way
    is missing); else why it cannot be read (a folder, a device, a name too long)."""
    try:
        mode = path.stat().st_mode
    except (FileNotFoundError, NotADirectoryError):
        return "missing"
    except OSError as exc:
        return exc.strerror or str(exc)
    except ValueError as exc:
        return str(exc)
    if stat.S_ISDIR(mode):
        return "it is a folder, not a YAML file"
    return None if stat.S_ISREG(mode) else "it is not a regular file"
