"""Problems found in a workflow, each pointing at a file, line and column.

A :class:`Diagnostic` prints as ``FILE:LINE:COL: error: LOC: MESSAGE`` where LOC is the dotted path
inside the document (``procedure.phases[1].subtasks[0].params.distance_mm``).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import NamedTuple


class Mark(NamedTuple):
    """A position in a source file; ``line`` and ``column`` are 1-based (0: unknown)."""

    file: str
    line: int
    column: int


UNKNOWN_MARK = Mark("<unknown>", 0, 0)


@dataclass(frozen=True)
class Diagnostic:
    """One problem in a workflow."""

    file: str
    line: int
    column: int
    loc: str
    message: str

    @classmethod
    def at(cls, mark: Mark | None, loc: str, message: str) -> Diagnostic:
        mark = mark or UNKNOWN_MARK
        return cls(mark.file, mark.line, mark.column, loc, message)

    def __str__(self) -> str:
        loc = f"{self.loc}: " if self.loc else ""
        return f"{self.file}:{self.line}:{self.column}: error: {loc}{self.message}"

    def to_json(self) -> dict:
        return asdict(self)


class WorkflowError(Exception):
    """Raised when a workflow cannot be used; carries every diagnostic found, each once (the same
    message at the same place is one problem however many checks found it), in file order."""

    def __init__(self, diagnostics: Sequence[Diagnostic]):
        self.diagnostics = sorted(dict.fromkeys(diagnostics), key=lambda d: (d.file, d.line, d.column))
        super().__init__("\n".join(str(d) for d in self.diagnostics))


class Loc(tuple):
    """A path inside the document, formatted only when shown: ``str(Loc(("a", 1)))`` is ``a[1]``."""

    def __str__(self) -> str:
        return format_loc(self)

    def child(self, *parts: str | int) -> Loc:
        return Loc(tuple(self) + parts)


def format_loc(path: Iterable[str | int]) -> str:
    """``("procedure", "phases", 1, "id")`` -> ``procedure.phases[1].id``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """A ``" (did you mean 'x'?)"`` suffix when a close match exists, else a list of choices."""
    choices = sorted(set(choices))
    close = difflib.get_close_matches(name, choices, n=1, cutoff=0.6)
    if close:
        return f" (did you mean '{close[0]}'?)"
    if choices and len(choices) <= 12:
        return f" (known: {', '.join(choices)})"
    return ""
