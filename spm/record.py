"""The run record: ``events.jsonl`` (one JSON object per event) and ``summary.json``.

Every event is written and flushed as it happens; the file is fsynced at every state change, fault
and at close, so a crash of the process loses nothing and a power cut at most the events since the
last state change.
"""

from __future__ import annotations

import json
import os
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

FSYNC_EVENTS = frozenset({"state", "fault", "safe_stop", "hand_over", "run_end", "subtask_end", "phase_end"})


def _default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "to_json"):
        return value.to_json()
    return str(value)


class RunRecorder:
    """Appends events to ``DIR/events.jsonl``; writes ``DIR/summary.json`` atomically."""

    def __init__(self, out_dir: Path, sim_clock: Callable[[], float] | None = None):
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / "events.jsonl"
        self._file = self.path.open("a", encoding="utf-8")
        self._seq = 0
        self._t0 = time.monotonic()
        self.sim_clock = sim_clock
        self.listeners: list[Callable[[dict], None]] = []

    def event(self, type_: str, **fields: Any) -> dict:
        sim = self.sim_clock() if self.sim_clock else None
        self._seq += 1
        event = {
            "seq": self._seq,
            "type": type_,
            "t_sim_s": round(sim, 6) if sim is not None else None,
            "t_wall_s": round(time.monotonic() - self._t0, 6),
            "wall_time": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
            **fields,
        }
        self._file.write(json.dumps(event, default=_default) + "\n")
        self._file.flush()
        if type_ in FSYNC_EVENTS:
            os.fsync(self._file.fileno())
        for listener in self.listeners:
            listener(event)
        return event

    def write_summary(self, summary: dict) -> Path:
        path = self.dir / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        with tmp.open("w", encoding="utf-8") as f:
            json.dump(summary, f, indent=2, default=_default)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        return path

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
