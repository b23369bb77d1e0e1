"""The run record: ``events.jsonl`` (one JSON object per event) and ``summary.json``.

Every event is one ``write`` of one complete line, and the file is fsynced at every state change,
fault and at close, so a crash of the process (even SIGKILL) loses nothing and tears no line, and a
power cut loses at most the events since the last state change.

Writing the record never raises into the run: the robot's safe stop must not depend on the disk.
When a write fails (disk full, file too large, I/O error), the recorder truncates the file back to
its last complete line, writes nothing more to it (so the record has no hole), and keeps the failure
in :attr:`RunRecorder.failure`; the engine then stops the run through the safe stop of every arm,
and the command line says what happened. A summary that cannot be written leaves no file behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from spm.backend import BackendError
from spm.run import interrupts

FSYNC_EVENTS = frozenset({"state", "fault", "safe_stop", "hand_over", "run_end", "subtask_end", "phase_end"})


class RecordError(BackendError):
    """The run record cannot be written: nothing more may move except a safe stop."""


@dataclass(frozen=True)
class RecordFailure:
    """Why and where the record stopped being written."""

    file: str
    """``events.jsonl``, ``summary.json`` or the image (``images/...``)."""
    error: str
    """The operating system's words, e.g. ``[Errno 28] No space left on device``."""
    last_seq: int
    """The last event written whole (0: none)."""

    def describe(self) -> str:
        where = f"after event {self.last_seq}" if self.last_seq else "before its first event"
        return f"writing {self.file} failed {where}: {self.error}"


def _default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "to_json"):
        return value.to_json()
    return str(value)


def write_whole(path: Path, data: bytes) -> None:
    """Write ``path`` atomically: it appears with all of ``data`` or not at all. The data goes into
    an unnamed file (``O_TMPFILE``) that is linked as ``path`` once complete and synced, so neither
    a failed write nor SIGKILL leaves a temporary file behind; where the file system has no
    unnamed files, into ``path.tmp``, removed if the write fails, then renamed."""
    try:
        fd = os.open(path.parent, os.O_TMPFILE | os.O_WRONLY, 0o644)
    except (AttributeError, OSError):  # not Linux, or a file system without O_TMPFILE
        return _write_through_named_tmp(path, data)
    try:
        _write_all(fd, data)
        os.fsync(fd)
        if path.exists():
            return _write_through_named_tmp(path, data)
        folder = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:  # a folder fd makes os.link call linkat(), which follows /proc/self/fd/N to the file
            os.link(f"/proc/self/fd/{fd}", path.name, dst_dir_fd=folder, follow_symlinks=True)
            os.fsync(folder)
        finally:
            os.close(folder)
    finally:
        os.close(fd)


def _write_through_named_tmp(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _os_error(exc: OSError) -> str:
    return f"[Errno {exc.errno}] {exc.strerror}" if exc.errno is not None else str(exc)


class RunRecorder:
    """Appends events to ``DIR/events.jsonl``; writes ``DIR/summary.json`` atomically.

    Raises :class:`RecordError` only when it is created, if ``DIR/events.jsonl`` cannot be opened
    (nothing has run yet); afterwards a failure is kept in :attr:`failure`, never raised.
    """

    def __init__(self, out_dir: Path, sim_clock: Callable[[], float] | None = None):
        self.dir = Path(out_dir)
        self.path = self.dir / "events.jsonl"
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            self._size = os.fstat(self._fd).st_size
        except OSError as exc:
            raise RecordError(f"cannot write the run record {self.path}: {_os_error(exc)}") from exc
        self._seq = 0
        self._written_seq = 0
        self._t0 = time.monotonic()
        self.sim_clock = sim_clock
        self.listeners: list[Callable[[dict], None]] = []
        self.failure: RecordFailure | None = None
        self._events_stopped = False
        self.unwritten = 0
        """Events not written since :attr:`failure` (they still reached the listeners)."""

    @property
    def events_written(self) -> int:
        return self._written_seq

    def event(self, type_: str, **fields: Any) -> dict:
        """Record one event (and hand it to the listeners, whether the write succeeded or not).
        SIGINT/SIGTERM do not tear it from its number: a signal received while it is written
        interrupts once the listeners have it."""
        with interrupts.deferred() as kept:
            event = self._numbered(type_, fields)
            line = (json.dumps(event, default=_default) + "\n").encode("utf-8")
            self._append(line, fsync=type_ in FSYNC_EVENTS)
        for listener in self.listeners:
            listener(event)
        if kept.signal is not None:
            raise KeyboardInterrupt(kept.signal)
        return event

    def _numbered(self, type_: str, fields: dict) -> dict:
        sim = self.sim_clock() if self.sim_clock else None
        self._seq += 1
        return {
            "seq": self._seq,
            "type": type_,
            "t_sim_s": round(sim, 6) if sim is not None else None,
            "t_wall_s": round(time.monotonic() - self._t0, 6),
            "wall_time": datetime.now(UTC).isoformat(timespec="milliseconds"),
            **fields,
        }

    def _append(self, line: bytes, fsync: bool) -> None:
        """One ``write`` of ``line``; a short or failed write is undone (the file is truncated
        back to its last complete line) and ends the writing of the record."""
        if self._events_stopped or self._fd is None:
            self.unwritten += 1
            return
        fd = self._fd
        try:
            _write_all(fd, line)  # one write: a regular file is short only when it cannot grow
        except OSError as exc:
            self._undo_partial_line(fd)
            self._fail("events.jsonl", exc)
            self.unwritten += 1
            return
        self._size += len(line)
        self._written_seq = self._seq
        if fsync:
            self._sync(fd)

    def _undo_partial_line(self, fd: int) -> None:
        try:
            os.ftruncate(fd, self._size)
        except OSError:  # the torn tail stays; a reader names its line
            pass

    def _sync(self, fd: int) -> None:
        try:
            os.fsync(fd)
        except OSError as exc:
            self._fail("events.jsonl", exc)

    def _fail(self, file: str, exc: OSError) -> None:
        """Keep the first failure; events stop being written only when ``events.jsonl`` failed (an
        image that could not be written leaves room for the events of the safe stop)."""
        if self.failure is None:
            self.failure = RecordFailure(file, _os_error(exc), self._written_seq)
        self._events_stopped = self._events_stopped or file == "events.jsonl"

    def write_image(self, name: str, image: Any) -> str | None:
        """Write ``image`` (an OpenCV array) as ``DIR/images/NAME``: ``.jpg`` at quality 92 (about
        4x faster than PNG: illustrations written every iteration), any other name as a PNG
        (lossless, what ``spm replay`` re-runs). Returns the path relative to ``DIR``, or None if
        it could not be written: then the record has failed (:attr:`failure` names the image and
        the operating system's words, e.g. a full disk) and the engine stops the run safely."""
        import cv2

        if self.failure is not None:
            return None
        relative = f"images/{name}"
        flags = [cv2.IMWRITE_JPEG_QUALITY, 92] if name.endswith(".jpg") else [cv2.IMWRITE_PNG_COMPRESSION, 1]
        encoded, data = cv2.imencode(".jpg" if name.endswith(".jpg") else ".png", image, flags)
        if not encoded:
            raise ValueError(f"OpenCV cannot encode an image of shape {getattr(image, 'shape', None)} as {name}")
        final = self.dir / relative
        partial = final.with_name(f".{final.name}.partial")
        try:
            final.parent.mkdir(exist_ok=True)
            partial.write_bytes(data.tobytes())
            os.replace(partial, final)  # the image appears whole or not at all (not synced: the events are)
        except OSError as exc:
            self._fail(relative, exc)
            with contextlib.suppress(OSError):  # no torn image left behind, if the disk lets us
                partial.unlink(missing_ok=True)
            return None
        return relative

    def write_summary(self, summary: dict) -> Path | None:
        """``DIR/summary.json`` written whole or not at all (never a partial or empty file, even
        after SIGKILL); None if it could not be written (then :attr:`failure` says why)."""
        path = self.dir / "summary.json"
        try:
            write_whole(path, (json.dumps(summary, indent=2, default=_default) + "\n").encode("utf-8"))
        except OSError as exc:
            self._fail("summary.json", exc)
            return None
        return path

    def close(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            if self.failure is None:
                os.fsync(fd)
        except OSError as exc:
            self._fail("events.jsonl", exc)
        finally:
            os.close(fd)
