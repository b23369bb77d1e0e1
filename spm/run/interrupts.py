"""SIGINT, SIGTERM and SIGHUP as the ``spm`` command line handles them (SIGHUP: the terminal
that ran ``spm run`` was closed; without a handler it would end the process with no safe stop).

- The first signal becomes one :class:`KeyboardInterrupt` wherever the process is (start-up
  imports included): the engine turns it into a safe stop of every arm and exit 130.
- Later signals do not raise: the process is already stopping, and a second ``KeyboardInterrupt``
  could only cut that short (the safe stop, the summary). They are counted, and named when the
  process exits. ``SIGKILL`` still ends a process that hangs.
- Inside :func:`deferred` (a safe stop, the summary being written), a signal does not raise
  either: it is kept, and the block hands it to its code once it ends (:class:`Kept`).

Only :func:`install` changes the process's handlers: a library user of :mod:`spm` (a test, a
notebook) keeps its own until it calls it. Without it, :func:`deferred` defers nothing.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager

SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)  # no SIGHUP on Windows
# no dataclasses here: this module is imported before the handlers go in, so it must be quick


class _State:
    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Back to the state before :func:`install`: no handler, no signal received."""
        self.installed = False
        self.raised: str | None = None
        """The name of the signal that raised the KeyboardInterrupt, once one did."""
        self.later = 0
        """Signals received after that one (not raised)."""
        self.deferring = 0
        self.pending: str | None = None
        """A signal received inside :func:`deferred`, not yet taken."""


_state = _State()


def _on_signal(signum: int, frame) -> None:
    name = signal.Signals(signum).name
    if _state.raised is not None or _state.pending is not None:
        _state.later += 1
        return
    if _state.deferring:
        _state.pending = name
        return
    _state.raised = name
    raise KeyboardInterrupt(name)


def install() -> Callable[[], None]:
    """Handle :data:`SIGNALS` as this module says, from a clean state; returns a function that
    puts the previous handlers back (and forgets the signals received). SIGINT is handled even when
    the shell that started the process ignores it (a background job): Ctrl-C must always stop the
    robot safely."""
    _state.reset()
    previous = {sig: signal.signal(sig, _on_signal) for sig in SIGNALS}
    _state.installed = True

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        _state.reset()

    return restore


def settle() -> None:
    """The process ends now, with its command's exit code: :data:`SIGNALS` are ignored from
    here on (the interpreter's shutdown would otherwise put their default back, and a late
    SIGTERM would kill the process instead of letting it exit)."""
    if _state.raised is None:
        _state.raised = _state.pending or "none"
        _state.pending = None
    for sig in SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


class Kept:
    """What :func:`deferred` kept: the name of the signal received inside it, or None."""

    def __init__(self) -> None:
        self.signal: str | None = None


@contextmanager
def deferred() -> Iterator[Kept]:
    """A block that a signal must not cut short. A signal received inside it does not raise: when
    the outermost such block ends, it is in the yielded :class:`Kept` and counts as the signal
    that stops the process (later ones do not raise), so the caller must act on it."""
    kept = Kept()
    _state.deferring += 1
    try:
        yield kept
    finally:
        _state.deferring -= 1
        if _state.deferring == 0 and _state.pending is not None:
            kept.signal, _state.raised, _state.pending = _state.pending, _state.pending, None


def received() -> str | None:
    """The name of the signal that stopped (or is stopping) the process, if one did since
    :func:`install`."""
    if not _state.installed or _state.raised == "none":
        return None
    return _state.raised or _state.pending


def later_signals() -> int:
    """How many signals arrived after the one that stopped the process."""
    return _state.later


def describe() -> str:
    """``interrupted (SIGTERM)``, and how many later signals were ignored while stopping."""
    name, later = received(), later_signals()
    more = f"; {later} later signal{'s' if later != 1 else ''} ignored while stopping" if later else ""
    return f"interrupted{f' ({name})' if name else ''}{more}"
