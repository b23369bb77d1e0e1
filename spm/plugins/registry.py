"""The registry: every subtask, primitive, backend and perception component by name, with the
plugin that registered it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

KINDS = ("subtask", "primitive", "backend", "perception", "command", "sweep_function")


class RegistryError(Exception):
    """A plugin registered something invalid, or a name twice."""


@dataclass
class Entry:
    kind: str
    name: str
    component: Any
    plugin: str


@dataclass
class Registry:
    entries: dict[str, dict[str, Entry]] = field(default_factory=lambda: {k: {} for k in KINDS})

    def add(self, kind: str, component: Any, plugin: str) -> None:
        name = getattr(component, "name", None)
        if not isinstance(name, str) or not name:
            raise RegistryError(f"plugin {plugin!r} registered a {kind} without a name: {component!r}")
        for attr in ("summary",):
            if not getattr(component, attr, None):
                raise RegistryError(f"plugin {plugin!r}: {kind} {name!r} has no {attr}")
        table = self.entries[kind]
        if name in table:
            raise RegistryError(
                f"{kind} {name!r} is registered twice: by plugin {table[name].plugin!r} and by plugin {plugin!r}"
            )
        table[name] = Entry(kind, name, component, plugin)

    def get(self, kind: str, name: str) -> Any | None:
        entry = self.entries[kind].get(name)
        return entry.component if entry else None

    def components(self, kind: str) -> dict[str, Any]:
        """Every component of ``kind`` by name (a snapshot: for many look-ups in a row)."""
        return {name: entry.component for name, entry in self.entries[kind].items()}

    def names(self, kind: str) -> list[str]:
        return sorted(self.entries[kind])

    def subtask(self, name: str) -> Any | None:
        return self.get("subtask", name)

    def primitive(self, name: str) -> Any | None:
        return self.get("primitive", name)

    def backend(self, name: str) -> Any | None:
        return self.get("backend", name)

    def perception(self, name: str) -> Any | None:
        return self.get("perception", name)

    def find(self, name: str) -> list[Entry]:
        """Every entry of any kind called ``name``."""
        return [t[name] for t in self.entries.values() if name in t]

    def by_plugin(self, plugin: str) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for kind, table in self.entries.items():
            names = sorted(n for n, e in table.items() if e.plugin == plugin)
            if names:
                out[kind] = names
        return out
