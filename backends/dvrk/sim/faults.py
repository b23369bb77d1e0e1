"""Fault injection of the simulator.

``KIND`` is one of:

- ``fault``: the arm goes to FAULT (motion stops, an ``error`` is published);
- ``stale``: the arm stops publishing its state (``measured_cp`` ... go stale); ``fresh`` resumes;
- ``replay``: the arm keeps publishing, but the state as it was, with its old stamp (a bridge
  re-sending its last message); ``fresh`` resumes;
- ``unstamped``: ``operating_state`` goes out with header stamp 0 (a console that leaves it unset);
- ``drop``: the next move command (``move_cp``, ``jaw/move_jp``) is ignored;
- ``reset``: clears everything: DISABLED, not homed, publishing, no pending drops.

On the command line ``--fault ARM:KIND@N`` fires on the arm's N-th move command (1-based; before
the command is handled), ``--fault ARM:KIND+S`` S seconds of simulated time after start. At run
time, publish ``"ARM KIND"`` (std_msgs/String) on ``/dvrk_sim/inject``. ARM is the namespace
(``PSM1``) or the workflow's arm name (``psm1``), case-insensitive.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

KINDS = ("fault", "stale", "replay", "fresh", "unstamped", "drop", "reset")


@dataclass
class Trigger:
    arm: str
    kind: str
    at_command: int | None = None
    after_s: float | None = None
    fired: bool = False


def parse(text: str) -> Trigger:
    """``ARM:KIND@N`` or ``ARM:KIND+S``; ValueError with the expected form."""
    m = re.fullmatch(r"([A-Za-z][A-Za-z0-9_]*):([a-z]+)(?:@(\d+)|\+(\d+(?:\.\d*)?))", text.strip())
    if not m or m.group(2) not in KINDS:
        raise ValueError(f"--fault {text!r}: expected ARM:KIND@N or ARM:KIND+SECONDS with KIND one of {', '.join(KINDS)}")
    at = int(m.group(3)) if m.group(3) else None
    if at is not None and at < 1:
        raise ValueError(f"--fault {text!r}: N counts move commands from 1")
    return Trigger(m.group(1).lower(), m.group(2), at, float(m.group(4)) if m.group(4) else None)


def parse_inject(text: str) -> tuple[str, str]:
    """``"ARM KIND"`` of the inject topic -> (arm, kind); ValueError otherwise."""
    parts = text.split()
    if len(parts) != 2 or parts[1] not in KINDS:
        raise ValueError(f"inject {text!r}: expected 'ARM KIND' with KIND one of {', '.join(KINDS)}")
    return parts[0].lower(), parts[1]
