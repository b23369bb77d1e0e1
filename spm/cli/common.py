"""Shared CLI plumbing: clean errors on stderr with exit 2, never a traceback for bad input."""

from __future__ import annotations

import json
import sys

from spm.diagnostics import WorkflowError


class UsageError(Exception):
    """Bad input given on the command line; printed as ``spm: error: ...``, exit 2."""


def counted(n: int, noun: str) -> str:
    """``counted(1, "phase")`` is ``1 phase``, ``counted(2, "phase")`` ``2 phases``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj, indent=2) + "\n")


def report_workflow_error(exc: WorkflowError, as_json: bool) -> int:
    if as_json:
        print_json({"valid": False, "errors": [d.to_json() for d in exc.diagnostics]})
    else:
        for d in exc.diagnostics:
            print(d, file=sys.stderr)
        print(f"{counted(len(exc.diagnostics), 'error')}; nothing was run", file=sys.stderr)
    return 2
