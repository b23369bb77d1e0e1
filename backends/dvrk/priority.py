"""The scheduling priority (Unix nice) of the dVRK backend and of ``spm dvrk-sim``.

On Linux the nice value belongs to a thread: :func:`set_nice` changes the calling thread's, which
the threads it starts afterwards inherit (the ROS receive threads), and :func:`restore_nice` puts
that same thread back, whichever thread calls it. Threads started in between keep the value.
"""

from __future__ import annotations

import errno
import os
import sys
import threading
from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class NiceChange:
    """What :func:`set_nice` changed: the thread (0: the process) and its nice value before."""

    thread: int
    previous: int
    value: int


def _this_thread() -> int:
    return threading.get_native_id() if sys.platform.startswith("linux") else 0


def set_nice(value: int, warn: Callable[[str], None]) -> NiceChange | None:
    """Set the calling thread's nice value; returns the change to undo, or None when nothing
    changed (already at ``value``, or not permitted: ``warn`` gets the reason; best effort, since
    a late state then trips the watchdog, which is safe)."""
    thread = _this_thread()
    try:
        previous = os.getpriority(os.PRIO_PROCESS, thread)
        if previous == value:
            return None
        os.setpriority(os.PRIO_PROCESS, thread, value)
    except OSError as exc:
        warn(f"cannot set the scheduling priority to nice {value} ({exc.strerror})")
        return None
    return NiceChange(thread, previous, value)


def restore_nice(change: NiceChange | None, warn: Callable[[str], None]) -> None:
    """Undo :func:`set_nice`'s ``change`` (None: nothing to undo); ``warn`` if not permitted."""
    if change is None:
        return
    try:
        os.setpriority(os.PRIO_PROCESS, change.thread, change.previous)
    except OSError as exc:
        if exc.errno == errno.ESRCH:  # that thread has ended: nothing is left at that priority
            return
        warn(f"cannot restore the scheduling priority to nice {change.previous} ({exc.strerror})")
