"""The scheduling priority of the dVRK backend and of ``spm dvrk-sim``: Unix nice, and real-time.

On Linux the nice value and the scheduling policy belong to a thread: :func:`set_nice` and
:func:`set_realtime` change the calling thread's, which the threads it starts afterwards inherit
(the ROS receive threads), and :func:`restore_nice` / :func:`restore_realtime` put that same thread
back, whichever thread calls them. Threads started in between keep the value.

A nice value only weighs a thread against the others; under a load that keeps every core busy a
thread at nice -10 still waited 30-115 ms for a core (measured, issue 14). A real-time thread
(``SCHED_FIFO``) runs as soon as it is runnable, ahead of every ordinary thread: the simulator's
tick, which must publish every 10 ms, runs so (``spm dvrk-sim --rt-priority``), as the dVRK
console's control loop does on its own PC. Linux keeps 5 % of each second for ordinary threads
(``sched_rt_runtime_us``), so a real-time thread cannot freeze the machine.
"""

from __future__ import annotations

import errno
import os
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass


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


@dataclass(frozen=True)
class RealtimeChange:
    """What :func:`set_realtime` changed: the thread (0: the calling one) and its policy before."""

    thread: int
    policy: int
    priority: int


def set_realtime(priority: int, warn: Callable[[str], None]) -> RealtimeChange | None:
    """Make the calling thread real-time (``SCHED_FIFO`` at ``priority``, 1-99); returns the change
    to undo, or None when nothing changed (``priority`` 0, not Linux, or not permitted: ``warn``
    gets the reason; best effort like :func:`set_nice`)."""
    if priority == 0:
        return None
    if not hasattr(os, "sched_setscheduler"):
        warn(f"real-time priority {priority}: not available on {sys.platform}")
        return None
    thread = _this_thread()
    try:
        before = RealtimeChange(thread, os.sched_getscheduler(thread), os.sched_getparam(thread).sched_priority)
        os.sched_setscheduler(thread, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        warn(f"cannot set the real-time priority {priority} (SCHED_FIFO: {exc.strerror}; needs root or CAP_SYS_NICE)")
        return None
    return before


def restore_realtime(change: RealtimeChange | None, warn: Callable[[str], None]) -> None:
    """Undo :func:`set_realtime`'s ``change`` (None: nothing to undo)."""
    if change is None:
        return
    try:
        os.sched_setscheduler(change.thread, change.policy, os.sched_param(change.priority))
    except OSError as exc:
        if exc.errno == errno.ESRCH:
            return
        warn(f"cannot restore the scheduling policy ({exc.strerror})")
