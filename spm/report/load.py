"""Reading a run record: ``events.jsonl`` line by line (a cut or corrupt line is skipped with a
warning naming it) and ``summary.json`` (optional: a crashed run may not have written it).

A field the page reads as a number that is not one (``"seq": "x"``, a NaN ``duration_s``) is a
warning naming the file, the line and the field; the page treats it as missing."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

WHOLE = "a whole number"
FINITE = "a finite number"
NUMERIC_FIELDS = {"seq": WHOLE, "t_sim_s": FINITE, "t_wall_s": FINITE, "duration_s": FINITE, "iterations": WHOLE, "iteration": WHOLE}
"""The event and summary fields the page reads as numbers, and what each must be."""


class ReportError(Exception):
    """The report cannot be built (or written); the message says why."""


class RecordError(ReportError):
    """The folder holds no readable run record."""


@dataclass
class Record:
    dir: Path
    events: list[dict]
    summary: dict | None
    warnings: list[str] = field(default_factory=list)


def load_record(run_dir: Path) -> Record:
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise RecordError(f"{run_dir}: no such folder")
    if not run_dir.is_dir():
        raise RecordError(f"{run_dir}: not a folder (give the run record folder)")
    path = run_dir / "events.jsonl"
    if not path.is_file():
        raise RecordError(f"{run_dir}: no events.jsonl: not a run record folder")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordError(f"{path}: cannot read: {exc.strerror or exc}") from None
    warnings: list[str] = []
    events, line_numbers = _parse_events(path, data, warnings)
    if not events:
        raise RecordError(f"{path}: no readable event" + (f" ({warnings[0]})" if warnings else " (the file is empty)"))
    warnings += _field_warnings(zip(line_numbers, events), lambda n: f"{path}:{n}: ")
    summary = _read_summary(run_dir / "summary.json", warnings)
    if summary is not None:
        items = [(i, item) for i, item in enumerate(summary.get("subtasks", [])) if isinstance(item, dict)]
        warnings += _field_warnings(items, lambda i: f"{run_dir / 'summary.json'}: subtasks[{i}].")
    return Record(run_dir, events, summary, warnings)


def _parse_events(path: Path, data: bytes, warnings: list[str]) -> tuple[list[dict], list[int]]:
    """The events and the (1-based) line of each."""
    lines = data.split(b"\n")
    whole = _parse_whole(lines)
    if whole is not None:
        return whole, [i + 1 for i, raw in enumerate(lines) if raw.strip()]
    return _parse_line_by_line(path, lines, data, warnings)


def _field_warnings(located, place: Callable[[object], str]) -> list[str]:
    """One warning per field of :data:`NUMERIC_FIELDS` that is not what it must be somewhere in
    ``located`` (``(key, mapping)`` pairs; ``place(key)`` the text before the field's name: the
    file and line, or the file and the place in the summary), at its first place, with how many
    more. 0.3 s of CPU over 200,000 events (8 % of reading them)."""
    bad: dict[str, list] = {}
    fields = tuple(NUMERIC_FIELDS.items())
    for key, item in located:
        for name, kind in fields:
            value = item.get(name)
            kind_of_value = type(value)  # inline, not a function: this runs six times an event
            if value is None or kind_of_value is int or (kind_of_value is float and math.isfinite(value) and (kind is FINITE or value.is_integer())):
                continue
            if name in bad:
                bad[name][2] += 1
            else:
                bad[name] = [key, value, 0]
    out = []
    for name, (key, value, more) in bad.items():
        shown = json.dumps(value)
        shown = shown if len(shown) <= 40 else shown[:39] + "…"
        also = f" (and {more} more)" if more else ""
        out.append(f"{place(key)}{name} is {shown}, not {NUMERIC_FIELDS[name]}{also}; the page treats it as missing")
    return out


def _parse_whole(lines: list[bytes]) -> list[dict] | None:
    """Every line at once, as one JSON array (twice as fast as line by line: 200,000 events in about
    a second); None if any line is not one event, so that the line-by-line pass names it."""
    kept = [raw.strip() for raw in lines if raw.strip()]
    if not all(raw.startswith(b"{") and raw.endswith(b"}") for raw in kept):
        return None  # a cut line (the last one, after a crash) or one that is not an object
    try:
        events = json.loads(b"[" + b",".join(kept) + b"]")
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    if len(events) != len(kept) or not all(isinstance(e, dict) and isinstance(e.get("type"), str) for e in events):
        return None  # a line with two values, or a value that is not an event
    return events


def _parse_line_by_line(path: Path, lines: list[bytes], data: bytes, warnings: list[str]) -> tuple[list[dict], list[int]]:
    last = max((i for i, raw in enumerate(lines) if raw.strip()), default=-1)
    cut = not data.endswith(b"\n")
    events: list[dict] = []
    line_numbers: list[int] = []
    for i, raw in enumerate(lines):
        if not raw.strip():
            continue
        where = f"{path}:{i + 1}"
        try:
            event = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError:
            warnings.append(f"{where}: not UTF-8 text; line skipped")
            continue
        except json.JSONDecodeError as exc:
            tail = " (the last line, cut off: the run did not finish writing it)" if i == last and cut else ""
            warnings.append(f"{where}: not valid JSON ({exc.msg}, column {exc.colno}){tail}; line skipped")
            continue
        if not isinstance(event, dict) or not isinstance(event.get("type"), str):
            warnings.append(f"{where}: not an event (a JSON object with a 'type'); line skipped")
            continue
        events.append(event)
        line_numbers.append(i + 1)
    return events, line_numbers


def _read_summary(path: Path, warnings: list[str]) -> dict | None:
    if not path.exists():
        warnings.append(f"{path.parent}: no summary.json (the run did not finish): statuses derived from the events")
        return None
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        warnings.append(f"{path}: unreadable ({exc}): statuses derived from the events")
        return None
    if not isinstance(summary, dict) or not isinstance(summary.get("subtasks", []), list):
        warnings.append(f"{path}: not a run summary: statuses derived from the events")
        return None
    return summary
