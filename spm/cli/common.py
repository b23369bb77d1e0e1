"""Shared CLI plumbing: clean errors on stderr with exit 2, never a traceback for bad input."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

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


# ------------------------------------------------------------------------------- argparse types
# Each is a ``type=`` of ``add_argument``: it returns the converted value or raises
# ArgumentTypeError, which argparse prints as ``spm CMD: error: argument --FLAG: MESSAGE`` (exit 2),
# so the message names the value and the problem, and the flag comes from argparse.


def finite_float(text: str) -> float:
    """A finite number (not nan, inf or a value too large for a float)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive_float(text: str) -> float:
    """A finite number above 0."""
    value = finite_float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return value


def float_in(lo: float, hi: float, unit: str) -> Callable[[str], float]:
    """The type of a finite number in [``lo``, ``hi``] ``unit`` (a plausible physical range)."""

    def convert(text: str) -> float:
        value = finite_float(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} must be in [{lo:g}, {hi:g}] {unit}")
        return value

    convert.__name__ = f"number in [{lo:g}, {hi:g}] {unit}"
    return convert


def int_in(lo: int, hi: int, unit: str) -> Callable[[str], int]:
    """The type of a whole number in [``lo``, ``hi``] ``unit``."""

    def convert(text: str) -> int:
        try:
            value = int(text) if len(text) <= 30 else None  # int() of 4,301 digits raises
        except ValueError:
            value = None
        if value is None or not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number in [{lo}, {hi}] {unit}")
        return value

    convert.__name__ = f"whole number in [{lo}, {hi}] {unit}"
    return convert


def input_file(text: str) -> Path:
    """An existing file to read (not a folder)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a folder, not a file")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return path


def output_file(text: str) -> Path:
    """A file to write: not a folder, in a folder that exists."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a folder; give the file to write")
    parent = path.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: no folder {parent}" + (" (it is a file)" if parent.exists() else ""))
    return path


def output_image(text: str) -> Path:
    """An image file to write (:func:`output_file`) whose suffix names a format OpenCV can write."""
    path = output_file(text)
    import cv2

    if not cv2.haveImageWriter(str(path)):
        suffix = f"suffix {path.suffix!r}" if path.suffix else "no suffix"
        raise argparse.ArgumentTypeError(f"{text}: {suffix} is not an image format OpenCV can write (use .png or .jpg)")
    return path


def output_folder(text: str) -> Path:
    """A folder to write into (created if missing): not an existing file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a file, not a folder")
    blocker = next((p for p in path.parents if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: {blocker} is a file, not a folder")
    return path


@contextmanager
def writing(flag: str, path: Path) -> Iterator[None]:
    """Turn an ``OSError`` while writing ``path`` (given as ``flag``) into a :class:`UsageError`
    naming both (a full disk, no permission, a folder removed meanwhile)."""
    try:
        yield
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot write: {exc.strerror or exc}") from None


def write_image(flag: str, path: Path, image) -> None:
    """``cv2.imwrite`` of ``image`` to ``path`` (given as ``flag``); a :class:`UsageError` naming
    both if OpenCV cannot write it."""
    import cv2

    with writing(flag, path):
        try:
            ok = cv2.imwrite(str(path), image)
        except cv2.error as exc:
            raise UsageError(f"{flag} {path}: OpenCV cannot write it: {str(exc).strip().splitlines()[-1]}") from None
    if not ok:
        raise UsageError(f"{flag} {path}: OpenCV could not write the image there")
